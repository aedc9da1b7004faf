"""Table I of the ratchet task (000 §IV-B) from per-setting outcomes, counted as the paper counts.

The paper's execution rules: "if grasping fails, the robot retries grasping. If mating the socket with the
bolt fails, the robot skips tightening and continue[s]." So its totals differ per subtask:

  (a) grasp:    successful grasps / grasp attempts (22 / 24: two attempts failed and were retried);
  (b) mate:     successes / settings in which the ratchet was grasped (22);
  (c) tighten:  successes / settings in which it was attempted, i.e. mated (19);
  (d) remove:   successes / settings in which the ratchet was grasped (removal runs after a skipped tightening);
  (e) put back: successes / settings in which it was attempted;
  complete:     settings where every subtask succeeded / grasp attempts (the paper: 14 / 24 "trials").

An outcome row per setting (dict): "a_attempts" (int >= 0), and per subtask s in a..e "s_attempted" (bool) and
"s_success" (bool). `table_i` checks the rows are consistent with the rules before counting.
"""

from __future__ import annotations

import numpy as np

from atgjax.studies.ratchet_settings import PAPER_COMPLETE, PAPER_TABLE_I, SUBTASKS


def _get(row, key, i):
    if key not in row:
        raise ValueError(f"outcomes[{i}]: missing {key!r}")
    return row[key]


def check_outcomes(rows) -> None:
    """Raise ValueError when a row breaks the execution rules (a subtask attempted without its prerequisite,
    a success without an attempt, a negative attempt count)."""
    for i, r in enumerate(rows):
        att = int(_get(r, "a_attempts", i))
        if att < 0:
            raise ValueError(f"outcomes[{i}].a_attempts: expected >= 0, got {att}")
        for s in SUBTASKS:
            if bool(_get(r, f"{s}_success", i)) and not bool(_get(r, f"{s}_attempted", i)):
                raise ValueError(f"outcomes[{i}]: subtask {s} succeeded without being attempted")
        if bool(r["a_attempted"]) != (att > 0):
            raise ValueError(f"outcomes[{i}]: a_attempted must equal a_attempts > 0")
        grasped = bool(r["a_success"])
        for s in ("b", "d"):
            if bool(r[f"{s}_attempted"]) and not grasped:
                raise ValueError(f"outcomes[{i}]: subtask {s} attempted without a grasped ratchet")
        if bool(r["c_attempted"]) and not bool(r["b_success"]):
            raise ValueError(f"outcomes[{i}]: tightening attempted although mating failed (the paper skips it)")


def table_i(rows) -> dict:
    """{subtask: (successes, total), "complete": (successes, grasp attempts), "complete_settings": (successes,
    settings)} counted as the paper's Table I (see the module docstring)."""
    rows = list(rows)
    check_outcomes(rows)
    out = {}
    att = np.array([int(r["a_attempts"]) for r in rows])
    ok = {s: np.array([bool(r[f"{s}_success"]) for r in rows], bool) for s in SUBTASKS}
    tried = {s: np.array([bool(r[f"{s}_attempted"]) for r in rows], bool) for s in SUBTASKS}
    out["a"] = (int(ok["a"].sum()), int(att.sum()))
    for s in ("b", "c", "d", "e"):
        out[s] = (int(ok[s].sum()), int(tried[s].sum()))
    complete = np.all(np.stack([ok[s] for s in SUBTASKS]), axis=0)
    out["complete"] = (int(complete.sum()), int(att.sum()))
    out["complete_settings"] = (int(complete.sum()), len(rows))
    return out


def _rate(pair) -> str:
    k, n = pair
    return f"{k} / {n}" + (f" ({100.0 * k / n:.0f} %)" if n else "")


def table_i_markdown(ours: dict, label: str = "atgjax (simulated)") -> str:
    """Table I as markdown, ours beside the paper's."""
    head = "| | " + " | ".join(f"({s})" for s in SUBTASKS) + " | complete |"
    sep = "|---" * (len(SUBTASKS) + 2) + "|"
    paper = "| paper (Robonaut-2) | " + " | ".join(_rate(PAPER_TABLE_I[s]) for s in SUBTASKS) + \
        f" | {_rate(PAPER_COMPLETE)} |"
    mine = f"| {label} | " + " | ".join(_rate(ours[s]) for s in SUBTASKS) + f" | {_rate(ours['complete'])} |"
    return "\n".join([head, sep, paper, mine])


__all__ = ["check_outcomes", "table_i", "table_i_markdown"]
