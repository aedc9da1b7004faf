"""Per-trial results of a sweep: CSV files written atomically after every chunk, resumable.

Layout of an output folder:

    run_state.json        fingerprint of the result-determining config (a restart resumes only if it matches)
    results.csv           the main curve: one row per (pool, n_demos, trial)
    results_<variant>.csv extra curves (e.g. `refined`, `single_demo2`), same columns

Columns (exactly, in this order): pool, n_demos, trial, r_x_m, r_y_m, r_theta_rad, b_x_m, b_y_m,
socket_error_m, success, iterations. `pool` (0..P-1) is the demonstration pool the ATG was learned from
(`demos.n_pools`; pool 0 is the study's only pool by default). A restarted run reads these files back and skips
every (variant, pool, n_demos, trial) already present, so an interrupted run loses at most the chunk in flight.
Files of the earlier layout (no `pool` column) read back as pool 0.
"""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path
from typing import Any

import numpy as np

from atgjax.utils.io import atomic_write_json, atomic_write_text, sha256_bytes

TRIAL_COLUMNS = (
    "pool",
    "n_demos",
    "trial",
    "r_x_m",
    "r_y_m",
    "r_theta_rad",
    "b_x_m",
    "b_y_m",
    "socket_error_m",
    "success",
    "iterations",
    "seated_error_m",
    "search_needed",
    "search_found",
)
_INT_COLUMNS = ("pool", "n_demos", "trial", "success", "iterations", "search_needed", "search_found")
# Earlier layouts, read back with defaults: before the structural search's columns, and before pools (pool 0).
_NO_SEARCH_COLUMNS = TRIAL_COLUMNS[:11]
_LEGACY_COLUMNS = _NO_SEARCH_COLUMNS[1:]
_DEFAULTS = {"pool": 0, "seated_error_m": float("nan"), "search_needed": 0, "search_found": 0}
MAIN_VARIANT = "main"


def csv_name(variant: str) -> str:
    """File name of a variant's CSV (`results.csv` for the main curve)."""
    if not variant.replace("_", "").isalnum():
        raise ValueError(f"variant: expected letters, digits and '_', got {variant!r}")
    return "results.csv" if variant == MAIN_VARIANT else f"results_{variant}.csv"


def fingerprint_sha(fingerprint: dict[str, Any]) -> str:
    """SHA-256 of a config fingerprint's canonical JSON."""
    return sha256_bytes(json.dumps(fingerprint, sort_keys=True, default=str).encode("utf-8"))


class TrialStore:
    """The finished trials of one output folder, keyed by (variant, pool, n_demos, trial).

    Args:
      out_dir: output folder (created).
      fingerprint: the result-determining part of the resolved config.
      resume: keep finished trials of an earlier run with the same fingerprint; with False, or when the
        fingerprint differs, earlier results are discarded (the CSVs are rewritten on the first chunk).
    """

    def __init__(self, out_dir: str | Path, fingerprint: dict[str, Any], resume: bool = True):
        self.out_dir = Path(out_dir)
        self.out_dir.mkdir(parents=True, exist_ok=True)
        self.sha = fingerprint_sha(fingerprint)
        self.rows: dict[str, dict[tuple[int, int, int], dict[str, Any]]] = {}
        self.resumed = 0
        state_path = self.out_dir / "run_state.json"
        same = False
        if resume and state_path.is_file():
            try:
                same = json.loads(state_path.read_text(encoding="utf-8")).get("fingerprint_sha256") == self.sha
            except (OSError, json.JSONDecodeError):
                same = False
        if same:
            for path in sorted(self.out_dir.glob("results*.csv")):
                variant = MAIN_VARIANT if path.name == "results.csv" else path.stem[len("results_"):]
                for row in read_csv(path):
                    self.rows.setdefault(variant, {})[(row["pool"], row["n_demos"], row["trial"])] = row
                    self.resumed += 1
        else:
            for path in self.out_dir.glob("results*.csv"):
                path.unlink()
        atomic_write_json(state_path, {"fingerprint_sha256": self.sha, "fingerprint": fingerprint})

    def done(self, variant: str, n_demos: int, trials, pool: int = 0) -> np.ndarray:
        """Bool mask over `trials`: True where (variant, pool, n_demos, trial) is already finished."""
        have = self.rows.get(variant, {})
        return np.asarray([(int(pool), int(n_demos), int(t)) in have for t in np.asarray(trials).reshape(-1)],
                          dtype=bool)

    def add(self, variant: str, rows: list[dict[str, Any]]) -> None:
        """Record finished trials and rewrite that variant's CSV atomically."""
        table = self.rows.setdefault(variant, {})
        for row in rows:
            missing = [c for c in TRIAL_COLUMNS if c not in row]
            if missing:
                raise ValueError(f"rows: a row lacks the columns {missing}")
            clean = {c: (int(row[c]) if c in _INT_COLUMNS else float(row[c])) for c in TRIAL_COLUMNS}
            table[(clean["pool"], clean["n_demos"], clean["trial"])] = clean
        write_csv(self.out_dir / csv_name(variant), [table[k] for k in sorted(table)])

    def get(self, variant: str) -> list[dict[str, Any]]:
        """The finished rows of a variant, sorted by (pool, n_demos, trial)."""
        table = self.rows.get(variant, {})
        return [table[k] for k in sorted(table)]

    def variants(self) -> list[str]:
        return sorted(self.rows)


def trial_rows(n_demos: int, trials, perturbations, socket_error_m, success, iterations,
               pool: int = 0, seated_error_m=None, search_needed=None, search_found=None) -> list[dict[str, Any]]:
    """Rows for a chunk of trials of one ATG.

    Args:
      n_demos: demonstrations the ATG was built from (the first n of its pool).
      trials: (T,) trial indices into the grid.
      perturbations: (T, 5) rows (r_x, r_y, r_theta, b_x, b_y), metres / radians.
      socket_error_m: (T,) metres (after the a_VV, before seating: Fig. 11's metric). success: (T,) bool seated
        (simulator truth). iterations: (T,) a_VV iterations used.
      pool: the demonstration pool the ATG was learned from.
      seated_error_m: (T,) socket tip to its seated pose at the end, metres (None: NaN).
      search_needed, search_found: (T,) bool the structural search ran / the robot's own check found the socket
        seated (None: 0, no search).
    """
    trials = np.asarray(trials).reshape(-1)
    pert = np.asarray(perturbations, dtype=np.float64).reshape(trials.size, 5)
    err = np.asarray(socket_error_m, dtype=np.float64).reshape(-1)
    ok = np.asarray(success).reshape(-1)
    its = np.asarray(iterations).reshape(-1)
    seated = np.full(trials.size, np.nan) if seated_error_m is None else np.asarray(seated_error_m, np.float64).reshape(-1)
    needed = np.zeros(trials.size, bool) if search_needed is None else np.asarray(search_needed, bool).reshape(-1)
    found = np.zeros(trials.size, bool) if search_found is None else np.asarray(search_found, bool).reshape(-1)
    return [
        {
            "pool": int(pool),
            "n_demos": int(n_demos),
            "trial": int(trials[i]),
            "r_x_m": float(pert[i, 0]),
            "r_y_m": float(pert[i, 1]),
            "r_theta_rad": float(pert[i, 2]),
            "b_x_m": float(pert[i, 3]),
            "b_y_m": float(pert[i, 4]),
            "socket_error_m": float(err[i]),
            "success": int(bool(ok[i])),
            "iterations": int(its[i]),
            "seated_error_m": float(seated[i]),
            "search_needed": int(bool(needed[i])),
            "search_found": int(bool(found[i])),
        }
        for i in range(trials.size)
    ]


def write_csv(path: str | Path, rows: list[dict[str, Any]]) -> Path:
    """Write rows with exactly `TRIAL_COLUMNS`, atomically (floats with full precision)."""
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(TRIAL_COLUMNS)
    for row in rows:
        writer.writerow([row[c] if c in _INT_COLUMNS else repr(float(row[c])) for c in TRIAL_COLUMNS])
    return atomic_write_text(path, buf.getvalue())


def read_csv(path: str | Path) -> list[dict[str, Any]]:
    """Read a results CSV back (plain csv module, no pickles).

    Raises:
      ValueError: the header is neither `TRIAL_COLUMNS` nor the earlier layout without `pool` (read as pool 0).
    """
    with open(path, encoding="utf-8", newline="") as f:
        reader = csv.reader(f)
        header = tuple(next(reader, ()))
        if header not in (TRIAL_COLUMNS, _NO_SEARCH_COLUMNS, _LEGACY_COLUMNS):
            raise ValueError(f"{path}: expected columns {TRIAL_COLUMNS}, got {header}")
        out = []
        for rec in reader:
            if not rec:
                continue
            row = {c: (int(v) if c in _INT_COLUMNS else float(v)) for c, v in zip(header, rec)}
            out.append({**_DEFAULTS, **row})
    return out


def summarize_errors(rows: list[dict[str, Any]]) -> dict[int, dict[str, float]]:
    """Per n_demos: mean, median, std of socket_error_m, success rate and count over every row (all pools).

    When the rows come from more than one demonstration pool (`pool` column), each entry also has
    "n_pools", "per_pool_mean_error_m" (list, pools in ascending order), "per_pool_success_rate" (list) and
    "pool_std_of_mean_error_m": the sample standard deviation (ddof = 1) of the per-pool mean errors, i.e.
    the spread of the curve over independently drawn demonstration pools (the error bars of Fig. 11).
    """
    by_n: dict[int, list[dict[str, Any]]] = {}
    for row in rows:
        by_n.setdefault(int(row["n_demos"]), []).append(row)
    out = {}
    for n in sorted(by_n):
        err = np.asarray([r["socket_error_m"] for r in by_n[n]], dtype=np.float64)
        ok = np.asarray([r["success"] for r in by_n[n]], dtype=np.float64)
        its = np.asarray([r["iterations"] for r in by_n[n]], dtype=np.float64)
        needed = np.asarray([r.get("search_needed", 0) for r in by_n[n]], dtype=bool)
        found = np.asarray([r.get("search_found", 0) for r in by_n[n]], dtype=bool)
        out[n] = {
            "n_trials": int(err.size),
            "mean_error_m": float(np.mean(err)),
            "median_error_m": float(np.median(err)),
            "std_error_m": float(np.std(err)),
            "max_error_m": float(np.max(err)),
            "success_rate": float(np.mean(ok)),
            "successes": int(np.sum(ok)),
            "mean_iterations": float(np.mean(its)),
            # the structural search: how often it was needed, what the robot's check reported, and reports of a
            # seated socket that the simulator contradicts
            "search_needed_fraction": float(np.mean(needed)),
            "reported_seated": int(np.sum(found)),
            "false_seated_reports": int(np.sum(found & (ok < 0.5))),
        }
        pools = np.asarray([int(r.get("pool", 0)) for r in by_n[n]])
        ids = sorted(set(pools.tolist()))
        if len(ids) > 1:
            means = [float(np.mean(err[pools == p])) for p in ids]
            out[n].update({
                "n_pools": len(ids),
                "per_pool_mean_error_m": means,
                "per_pool_success_rate": [float(np.mean(ok[pools == p])) for p in ids],
                "pool_std_of_mean_error_m": float(np.std(np.asarray(means), ddof=1)),
            })
    return out
