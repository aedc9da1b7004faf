"""Learning from demonstration with scripted teleoperators (000 §III-B/C, §IV-A/B; 001 §IV-B).

For each task (ratchet grasp from the tool holder, drill grasp): record D scripted demonstrations with seeded
placements through `Recorder` and the real perception, save them, load them back, and build from the files
a single-demonstration ATG (demonstration 0) and a distilled ATG (all D). Writes, per task, under --out:

    demos/demo_<i>/            the recorded demonstrations (versioned, checksummed)
    atg_single.npz, atg_distilled.npz and .png drawings (cluster crops as thumbnails)
    rv_single.json / rv_distilled.json   the a_RV selection reports (what was chosen and why) + on-object stats
    rv_single.png / rv_distilled.png     the chosen features drawn on the keyframe images (000 Fig. 5 / 12 style)
and summary.json (timings, the a_RP offsets, fractions of chosen a_RV features on the object vs elsewhere,
measured with the renderer's segmentation: evaluation only, the learner never sees it).

    .venv/bin/python experiments/learn_from_demonstration.py --n-demos 3 --size 67   # ~1-2 min on 2 CPU cores

Measured on the shared 2-core CPU (load ~6, warm compile cache): --n-demos 3 --size 67, both tasks, 112 s
wall: recording 47 s (ratchet) + 32 s (drill), nearly all perception (~0.6-1 s per keyframe after one
compile per scene; physics 0.1-0.2 s), building the single + distilled ATGs and drawings 15-19 s per task.
With the untrained default AlexNet every traced feature of the ratchet + holder cluster falls on the ratchet's
checker-textured handle, so "ratchet over holder" is shown by the single and the distilled rule alike
(27/27 and 3/3 chosen feature positions on the ratchet, 0 on the holder, seed 0); the distilled rule keeps
only tuples seen in every demonstration (1 with 3 demonstrations of the ratchet, 8 of the drill).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from atgjax.graph import draw_atg, save_atg
from atgjax.learn import build_atg, draw_selection, load_demonstration, save_demonstration, selection_report
from atgjax.learn.demonstrators import DemoSim, record_task
from atgjax.learn.tasks import TASKS, task_spec
from atgjax.sim.truth import geom_ids
from atgjax.perception import features_on_geoms
from atgjax.utils import atomic_write_json
from atgjax.utils.jaxsetup import enable_compilation_cache

OBJECT_GEOMS = {"grasp_ratchet": ("ratchet_handle", "ratchet_head", "ratchet_socket"),
                "grasp_drill": ("drill_handle", "drill_body", "drill_chuck", "drill_tip", "drill_battery")}
OTHER_GEOMS = {"grasp_ratchet": ("holder_base", "holder_post_l", "holder_post_r"),
               "grasp_drill": ("left_palm", "left_forearm", "left_index", "left_middle", "left_thumb")}


def _thumbnails(res, demo) -> None:
    """Attach the cluster crop (bounding box of its pixels in demonstration 0's keyframe) to each node."""
    for (t, c), node_id in res.node_of.items():
        kf = demo.keyframe(t)
        ys, xs = np.nonzero(np.asarray(kf.cluster_labels) == c)
        if ys.size:
            res.atg.nodes[node_id].thumbnail = np.asarray(kf.rgb)[ys.min():ys.max() + 1, xs.min():xs.max() + 1]


def _on_object(sel, views, model, task) -> dict:
    obj, other = geom_ids(model, OBJECT_GEOMS[task]), geom_ids(model, OTHER_GEOMS[task])
    n = on_o = on_x = 0
    for d in range(sel.feature_uv.shape[0]):
        n += int(sel.valid.sum())
        on_o += int(features_on_geoms(sel.feature_uv[d], sel.valid, views[d, sel.step], obj).sum())
        on_x += int(features_on_geoms(sel.feature_uv[d], sel.valid, views[d, sel.step], other).sum())
    return {"chosen": n, "on_object": on_o, "on_other": on_x, "object_geoms": list(OBJECT_GEOMS[task]),
            "other_geoms": list(OTHER_GEOMS[task]), "fraction_on_object": on_o / n if n else None}


def run_task(task: str, out: Path, n_demos: int, size: int, seed: int) -> dict:
    times = {}
    t0 = time.perf_counter()
    sim = DemoSim(task_spec(task), width=size, height=size, seed=seed)
    demos, views = record_task(task, seed, n_demos, sim=sim, return_views=True)
    times["record_s"] = time.perf_counter() - t0
    times.update({k: round(v, 3) for k, v in sim.timings.items()})
    t0 = time.perf_counter()
    paths = [save_demonstration(d, out / "demos" / f"demo_{i}") for i, d in enumerate(demos)]
    loaded = [load_demonstration(p) for p in paths]
    times["save_load_s"] = time.perf_counter() - t0
    summary = {"task": task, "n_demos": n_demos, "size": size, "seed": seed, "steps": [s.to_json() for s in demos[0].steps],
               "weights": demos[0].meta.get("weights"), "atgs": {}}
    t0 = time.perf_counter()
    for name, subset in (("single", loaded[:1]), ("distilled", loaded)):
        res = build_atg(subset, name=f"{task}-{name}")
        _thumbnails(res, subset[0])
        save_atg(res.atg, out / f"atg_{name}.npz")
        draw_atg(res.atg, out / f"atg_{name}.png", title=f"{task}: {name} ({len(subset)} demo(s))")
        sel = res.selections[0]
        report = selection_report(sel)
        report["segmentation_check"] = _on_object(sel, views[: len(subset)], sim.model, task)
        atomic_write_json(out / f"rv_{name}.json", report)
        draw_selection(sel, subset, out / f"rv_{name}.png")
        summary["atgs"][name] = {
            "nodes": len(res.atg.nodes), "background_nodes": sum(n.background for n in res.atg.nodes),
            "rv_rule": sel.rule, "rv_features_chosen": int(sel.valid.sum()),
            "rv_palm_offset_m": np.asarray(sel.offsets[0]).tolist(),
            "rp_offsets_m": [np.asarray(a.offset_pos[0]).tolist() for a in res.actions[1:]],
            "segmentation_check": report["segmentation_check"]}
    times["build_s"] = time.perf_counter() - t0
    summary["timings_s"] = {k: round(float(v), 3) for k, v in times.items()}
    atomic_write_json(out / "summary.json", summary)
    return summary


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default="results/learn_from_demonstration", help="output folder")
    ap.add_argument("--tasks", default=",".join(TASKS), help=f"comma-separated, from {TASKS}")
    ap.add_argument("--n-demos", type=int, default=3, help="demonstrations per task (distilled ATG uses all)")
    ap.add_argument("--size", type=int, default=67, help="image width = height, pixels")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--cache", default=".jax_cache", help="persistent JAX compile cache folder")
    args = ap.parse_args(argv)
    enable_compilation_cache(args.cache)
    out = Path(args.out)
    t0 = time.perf_counter()
    results = {}
    for task in args.tasks.split(","):
        results[task] = run_task(task, out / task, args.n_demos, args.size, args.seed)
        for name, a in results[task]["atgs"].items():
            chk = a["segmentation_check"]
            print(f"{task} {name}: {a['nodes']} nodes ({a['background_nodes']} background), a_RV {a['rv_rule']} "
                  f"{a['rv_features_chosen']} features, {chk['on_object']}/{chk['chosen']} on the object, "
                  f"{chk['on_other']} on {'the holder' if task == 'grasp_ratchet' else 'the hand'}")
        print(task, json.dumps(results[task]["timings_s"]))
    results["total_s"] = round(time.perf_counter() - t0, 2)
    atomic_write_json(out / "summary.json", results)
    print(f"wrote {out} in {results['total_s']} s")
    return results


if __name__ == "__main__":
    main()
