"""The socket-placement report: our numbers beside the paper's (000 Fig. 11, Table II), as Markdown.

The paper's numbers are quoted, never used in computing ours.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from atgjax.utils.io import atomic_write_text

# 000 Table II (real Robonaut-2): distilled ATG from examples 1 and 2 vs the single-demonstration ATGs.
PAPER_TABLE2 = {
    "distilled": {"successes": 16, "trials": 22, "rate": 16 / 22},
    "single_1": {"successes": 0, "trials": 11, "rate": 0 / 11},
    "single_2": {"successes": 4, "trials": 11, "rate": 4 / 11},
}
# 000 Fig. 11 (simulation, 125 trials per ATG): qualitative shape only; the paper prints no table.
PAPER_FIG11_SHAPE = "large error at n = 1, much lower from n = 2, then flat for n = 2..5"


def curve_shape(summary: dict[int, dict[str, float]]) -> dict[str, Any]:
    """Describe a mean-error curve the way the paper's Fig. 11 is described.

    Returns:
      {"drop_ratio": mean error at n = 1 / mean over n >= 2, "spread_n2plus": (max - min) / mean over
       n >= 2, "paper_like": drop_ratio >= 2 and spread_n2plus <= 0.5} (None entries where n is missing).
    """
    ns = sorted(summary)
    if 1 not in summary or not [n for n in ns if n >= 2]:
        return {"drop_ratio": None, "spread_n2plus": None, "paper_like": None}
    rest = [summary[n]["mean_error_m"] for n in ns if n >= 2]
    mean_rest = sum(rest) / len(rest)
    drop = summary[1]["mean_error_m"] / max(mean_rest, 1e-12)
    spread = (max(rest) - min(rest)) / max(mean_rest, 1e-12)
    return {"drop_ratio": float(drop), "spread_n2plus": float(spread),
            "paper_like": bool(drop >= 2.0 and spread <= 0.5)}


def goal_checks(main: dict, table2: dict) -> dict[str, dict[str, Any]]:
    """The study's goals (Fig. 11's shape and Table II's ordering, as issue 14 states them) checked on a run.

    Returns {name: {"met": bool, "value": str}} for the goals whose inputs exist in this run.
    """
    out: dict[str, dict[str, Any]] = {}
    shape = curve_shape(main)
    if shape["drop_ratio"] is not None:
        out["mean error n=1 >= 2x mean over n>=2"] = {"met": shape["drop_ratio"] >= 2.0,
                                                      "value": f"{shape['drop_ratio']:.2f}x"}
        out["flat over n=2..5 (spread <= 30 %)"] = {"met": shape["spread_n2plus"] <= 0.3,
                                                    "value": f"{100 * shape['spread_n2plus']:.0f} %"}
    d, s1, s2 = (table2.get(k) for k in ("distilled", "single_1", "single_2"))
    if d and s1 and s2:
        out["distilled mating >= 0.727 and above both single-demo ATGs"] = {
            "met": d["rate"] >= 0.727 and d["rate"] > max(s1["rate"], s2["rate"]),
            "value": f"{d['rate']:.3f} vs {s1['rate']:.3f}, {s2['rate']:.3f}"}
    rates = {int(n): v["success_rate"] for n, v in main.items() if int(n) >= 2}
    if rates:
        out["mating >= 80 % at every n >= 2"] = {"met": min(rates.values()) >= 0.8,
                                                  "value": ", ".join(f"n={n}: {r:.2f}" for n, r in sorted(rates.items()))}
    return out


def _mm(x: float | None) -> str:
    return "-" if x is None else f"{x * 1000:.1f}"


def _frac(x) -> str:
    return "-" if x is None else f"{x:.2f}"


def render_report(summary: dict[str, Any]) -> str:
    """Markdown text of report.md from a summary dict (as written to summary.json), section by section."""
    lines: list[str] = []
    for section in (_intro, _fig11, _per_pool, _shape_and_goals, _table2, _refine, _videos, _timings,
                    _simplifications, _footer):
        lines.extend(section(summary))
    return "\n".join(lines)


def _is_oracle(summary: dict[str, Any]) -> bool:
    return ((summary.get("config") or {}).get("vision") or {}).get("features") == "oracle"


def _n_pools(summary: dict[str, Any]) -> int:
    return int(summary.get("n_pools") or 1)


def _intro(summary: dict[str, Any]) -> list[str]:
    lines = ["# Socket placement: accuracy vs number of demonstrations (000 §IV-C, §IV-D)", ""]
    if _is_oracle(summary):
        lines.append("**DIAGNOSTIC run, not the paper's method: oracle features.** The CNN features are replaced "
                     "by fixed object points read from the simulator (perfectly re-identified, exact positions); "
                     "demonstrations, distillation, "
                     "aspect matching, the a_VV loop, physics and seating are the study's own.")
        lines.append("")
    lines.append(summary.get("headline", ""))
    lines.append("")
    thr = summary.get("success_threshold_m")
    lines.append(f"Trials per ATG: {summary.get('n_trials')} (the paper's grid: {summary.get('grid_is_paper')}). "
                 f"Success: socket error ≤ {_mm(thr)} mm ({summary.get('success_threshold_source', '')}).")
    lines.append("")
    n_pools = _n_pools(summary)
    seeds = summary.get("pool_seeds") or []
    if n_pools > 1:
        lines.append(f"Demonstration pools: {n_pools} (independent pools, demonstration seeds {seeds[0]}..{seeds[-1]}). "
                     f"Every statistic below is over all pools' trials ({summary.get('n_trials')} trials per ATG and "
                     f"pool); the Fig. 11 error bars are the standard deviation of the per-pool mean errors; the "
                     f"Table II rates are aggregated (summed) over the {n_pools} pools.")
    else:
        lines.append(f"Demonstration pools: 1 (demonstration seed {seeds[0] if seeds else '-'}; "
                     "`--set demos.n_pools=P` repeats the study over P independently drawn pools for error bars).")
    lines.append("")
    return lines


def _fig11(summary: dict[str, Any]) -> list[str]:
    lines = ["## Fig. 11 analogue: socket position error per number of demonstrations", ""]
    pictures = summary.get("pictures") or {}
    if pictures.get("accuracy"):
        lines.extend([f"![socket error vs number of demonstrations]({pictures['accuracy']})", ""])
    if pictures.get("features"):
        lines.extend([f"Selected tool features of the n = 1, 2, 5 ATGs on the first demonstration's view: "
                      f"![selected tool features]({pictures['features']})", ""])
    lines.append("The error is the paper's Fig. 11 metric: the socket after the (closed-loop) a_VV, before seating. "
                 "Mated = seated at the end (simulator truth), after the seating a_RP and its structural search; "
                 "'search needed' = the socket rested on something after the drop; 'robot says seated' = the "
                 "search's own check (wrist load), with the reports the simulator contradicts.")
    lines.append("")
    lines.append("| curve | n demos | mean (mm) | median (mm) | std (mm) | mated | search needed | robot says seated "
                 "(false) | tool features on socket head | a_VV executed | mean a_VV executions |")
    lines.append("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for label, key in (("ATG", "per_n_demos"), ("ATG + optax-refined offsets", "refined_per_n_demos")):
        for n, s in sorted((summary.get(key) or {}).items(), key=lambda kv: int(kv[0])):
            head = s.get("tool_features_on_head_fraction")
            head_s = "-" if head is None else f"{head:.2f}"
            lines.append(f"| {label} | {n} | {_mm(s['mean_error_m'])} | {_mm(s['median_error_m'])} | "
                         f"{_mm(s['std_error_m'])} | {s['successes']}/{s['n_trials']} ({s['success_rate']:.3f}) | "
                         f"{_frac(s.get('search_needed_fraction'))} | {s.get('reported_seated', '-')} "
                         f"({s.get('false_seated_reports', '-')}) | "
                         f"{head_s} | {_frac(s.get('a_vv_executed_fraction'))} | {_frac(s.get('mean_iterations'))} |")
    return lines


def _per_pool(summary: dict[str, Any]) -> list[str]:
    n_pools = _n_pools(summary)
    if n_pools <= 1:
        return []
    lines = ["", "Per demonstration pool (mean error, mm):", ""]
    lines.append("| curve | n demos | " + " | ".join(f"pool {p}" for p in range(n_pools)) + " | std over pools |")
    lines.append("| --- | --- | " + " | ".join("---" for _ in range(n_pools)) + " | --- |")
    for label, key in (("ATG", "per_n_demos"), ("ATG + optax-refined offsets", "refined_per_n_demos")):
        for n, s in sorted((summary.get(key) or {}).items(), key=lambda kv: int(kv[0])):
            per = s.get("per_pool_mean_error_m")
            if per is None:
                continue
            lines.append(f"| {label} | {n} | " + " | ".join(_mm(v) for v in per)
                         + f" | {_mm(s.get('pool_std_of_mean_error_m'))} |")
    return lines


def _shape_and_goals(summary: dict[str, Any]) -> list[str]:
    shape = summary.get("fig11_shape") or {}
    lines = [""]
    lines.append(f"Paper (Fig. 11): {PAPER_FIG11_SHAPE}. Ours: error(n=1) / mean error(n≥2) = "
                 f"{shape.get('drop_ratio') if shape.get('drop_ratio') is None else round(shape['drop_ratio'], 2)}, "
                 f"spread over n≥2 = "
                 f"{shape.get('spread_n2plus') if shape.get('spread_n2plus') is None else round(shape['spread_n2plus'], 2)}"
                 f" → {'same shape' if shape.get('paper_like') else 'not the paper shape'}.")
    goals = summary.get("goals") or {}
    if goals:
        lines.append("")
        lines.append("Goals (issue 14): " + "; ".join(f"{k}: {'met' if v['met'] else 'NOT met'} ({v['value']})"
                                                     for k, v in goals.items()) + ".")
    lines.append("")
    return lines


def _table2(summary: dict[str, Any]) -> list[str]:
    n_pools = _n_pools(summary)
    t2 = summary.get("table2") or {}
    lines = ["## Table II analogue: distilled vs single-demonstration ATGs", ""]
    lines.append(f"| ATG | ours (simulation, grid trials{f', summed over {n_pools} pools' if n_pools > 1 else ''}) "
                 "| paper (Robonaut-2) |")
    lines.append("| --- | --- | --- |")
    for key, label in (("distilled", "distilled from demos 1 + 2"), ("single_1", "from demo 1 only"),
                       ("single_2", "from demo 2 only")):
        ours = t2.get(key)
        paper = PAPER_TABLE2[key]
        ours_s = "-" if not ours else f"{ours['successes']}/{ours['trials']} = {ours['rate']:.3f}"
        lines.append(f"| {label} | {ours_s} | {paper['successes']}/{paper['trials']} = {paper['rate']:.3f} |")
    lines.append("")
    if _is_oracle(summary):
        lines.append("With oracle features the perception is perfect: what remains is the "
                     "ATG loop's own error (feature-pair selection, offsets, the controller and the physics).")
    else:
        lines.append("Why our numbers differ from the paper's: the embedded AlexNet weights are an untrained seeded "
                     "initialisation, so a conv5 channel index is a weak, view-dependent feature identity: a "
                     "single-demonstration ATG's features are often not re-found in a new scene (the a_VV cannot run, "
                     "the hand does not move), and distilled ATGs keep only the few tuples seen in every demonstration. "
                     "Seating needs the a_VV to end within the bolt's capture range (1.0 mm radial clearance). With "
                     "trained weights (`--set vision.weights=PATH`) the features are expected to repeat better. "
                     "The diagnostic run with oracle features (`configs/socket_placement_oracle.yaml`) shows "
                     "what the rest of the loop achieves when features are re-found perfectly.")
    lines.append("")
    return lines


def _refine(summary: dict[str, Any]) -> list[str]:
    ref = summary.get("refine") or {}
    if not ref:
        return []
    return ["## Beyond the paper: offsets refined by gradient descent on the demonstrations", "",
            ref.get("note", ""), ""]


def _videos(summary: dict[str, Any]) -> list[str]:
    """Links to the trial videos (`summary["videos"]`, written by atgjax.studies.videos; paths relative to the
    report)."""
    videos = summary.get("videos") or {}
    if not videos:
        return []
    lines = ["## Trial videos: one successful and one failed trial per number of demonstrations", ""]
    if videos.get("error"):
        lines.extend([videos["error"], ""])
    if videos.get("legend"):
        lines.extend([videos["legend"], ""])
    for item in videos.get("items", []):
        outcome = "success" if item["sweep_success"] else "failure"
        note = "" if item["agrees_with_sweep"] else (
            f" (the unbatched re-run {'seated' if item['rerun_success'] else 'did not seat'}: batched and unbatched "
            "programs round differently)")
        lines.extend([f"n = {item['n_demos']}, trial {item['trial']}, {outcome}{note}:", "",
                      f"![n = {item['n_demos']}, trial {item['trial']}, {outcome}]({item['file']})", ""])
    lines.extend(f"- {why}" for why in videos.get("skipped", []))
    if videos.get("skipped"):
        lines.append("")
    return lines


def _timings(summary: dict[str, Any]) -> list[str]:
    timings = summary.get("timings_s") or {}
    if not timings:
        return []
    lines = ["## Timings", ""]
    if summary.get("resumed_trials"):
        lines.append(f"This invocation resumed {summary['resumed_trials']} finished trial rows (their sweep "
                     "time is not in these timings).")
        lines.append("")
    lines.append("| stage | seconds |")
    lines.append("| --- | --- |")
    lines.extend(f"| {k} | {v:.1f} |" for k, v in timings.items())
    lines.append("")
    return lines


def _simplifications(summary: dict[str, Any]) -> list[str]:
    simp = summary.get("simplifications") or []
    if not simp:
        return []
    return ["## What is simplified", "", *(f"- {s}" for s in simp), ""]


def _footer(summary: dict[str, Any]) -> list[str]:
    weights = summary.get("weights") or {}
    return [f"Weights: {weights.get('source')} (arch {weights.get('arch')}, trained: {weights.get('trained')}, "
            f"sha256 {str(weights.get('sha256'))[:16]}…). Git: {summary.get('git_sha')}.", ""]


def write_report(summary: dict[str, Any], path: str | Path) -> Path:
    """Write report.md atomically."""
    return atomic_write_text(path, render_report(summary))
