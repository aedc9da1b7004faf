"""Instance pose estimation study (ICRA'17 §IV-A, Table I) on the Washington RGB-D layout.

    atgjax run configs/pose_estimation.yaml [--set key=value ...] [--out DIR]

30° and 60° labelled frames are the memorized aspects, 45° frames the observations; the estimate is the
turntable angle of the MAP aspect under the GGD likelihood (appearance + pose descriptors, no location
descriptor, N5 = 30, N4 = 5, no conv3), in two forms (`pose_kernel`, which explains both): "normalized", eqs.
1-8 with the GGD partition function, in the reading `likelihood.reading` of eq. 3 -- "scaled_difference" (the
default: the GGD is the density of the scaled difference (r^x - r^z) / (r^x + r^z), partition function Z(1, beta))
or "as_written" (Z(r^x + r^z, beta), `atgjax.aspects.log_likelihood`) --, and "kernel", the GGD kernel without
any partition function. Baselines run on the same frames in the same run: a global CNN descriptor nearest
neighbour (masked conv5 max/mean pooled, fc7 when available; cosine), a depth-only nearest neighbour, and chance.
β, C_q (and the kernel's pose weight w_q) are also fitted with optax on held-out training views (`pose_fit`), and
the test error is reported with the paper's constants and with the fitted ones.

Outputs in `out_dir`: results.csv, summary.json, methods.png, matches.png.
"""

from __future__ import annotations

import copy
import csv
import dataclasses
import functools
import io
import json
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from atgjax.studies import pose_protocol as protocol
from atgjax.utils import atomic_write_json, atomic_write_text
from atgjax.utils.config import ConfigError, deep_merge


_TURNTABLE_FIELDS = ("categories", "instances_per_category", "frames_per_turn", "label_every", "width", "height",
                     "fovy_deg", "distance_m", "crop_margin_px", "depth_noise_m", "hole_fraction",
                     "write_unlabelled", "seed")


def default_config() -> dict:
    """Every knob of the study (units in the names); YAML configs are merged over this (unknown keys fail)."""
    return {
        "experiment": "pose_estimation",
        "seed": 0,
        "data": {
            "source": "turntable",  # "turntable" (synthetic, generated if missing) or "washington" (real files)
            "root": None,  # dataset root; turntable default: <out_dir>/turntable_data
            # a named size of atgjax.data.SIZES; any TurntableSpec field set here (not None) overrides it
            "turntable": {"size": "small", **{k: None for k in _TURNTABLE_FIELDS}},
            "categories": None,  # keep only these categories (None = all)
            "objects": None,  # keep only these object ids "<category>_<instance>" (None = all)
            "max_objects": None,  # first n objects in sorted order (None = all)
            "label_stride": 1,  # keep every n-th labelled frame per video (1 = the paper's: all of them)
            "strict": True,  # malformed names / incomplete frames raise instead of being skipped
        },
        "camera": {"focal_px": None, "full_width_px": 640, "full_height_px": 480},  # None: turntable.json / Kinect
        "features": {
            "arch": "caffenet",
            "weights": None,  # a weights file; None = $ATGJAX_WEIGHTS or the embedded untrained default
            "input_size_px": 99,  # crops are padded square and resized to this
            "n_per_layer": [30, 5, 0],  # (N5, N4, N3), the paper's pose setting
            "mask_dilate_px": 2,
            "batch": 1,  # frames per feature call; > 1 vmaps over frames (GPU)
        },
        # the paper's constants (ICRA'17 §III-B); forms: "normalized" = eqs. 1-8 with the GGD partition
        # function, eq. 3 in `reading` ("scaled_difference": Z(1, beta) of the scaled difference; "as_written":
        # Z(r^x + r^z, beta), atgjax.aspects.log_likelihood), "kernel" = the GGD kernel without any partition
        # function (pose_kernel.py); w_q weights the pose term of the kernel form; `main` is the form of
        # matches.png.
        "likelihood": {"beta": 0.1, "c_q": 0.1, "w_q": 1.0, "reading": "scaled_difference",
                       "forms": ["normalized", "kernel"], "main": "normalized"},
        "protocol": {"memory": "all", "match_chunk": 8},  # memory: "all" objects or "same_object"
        "baselines": {"global_cnn": True, "fc7": True, "depth": True, "depth_size_px": 24, "chance_draws": 200},
        "fit": {"enabled": True, "steps": 40, "learning_rate": 0.05, "batch": 8, "seed": 0},
        "output": {"n_match_examples": 4},
    }


def resolve_config(config: dict | None) -> dict:
    """Merge `config` over `default_config()` and validate it (before anything is written).

    Path-valued keys are checked here too: a `features.weights` file that cannot be used, and for
    `data.source: washington` a `data.root` that is not a readable dataset folder (scanned, no image read).

    Raises:
      UnknownKeyError (a ConfigError and a KeyError): a key the study does not know.
      ConfigError (a ValueError): a value of the wrong type or out of range, an unusable weights file or dataset
        root (named in the message).
    """
    cfg = deep_merge(default_config(), copy.deepcopy(dict(config or {})), strict=True)
    if cfg["experiment"] != "pose_estimation":
        raise ConfigError(f"experiment: expected 'pose_estimation', got {cfg['experiment']!r}")
    if cfg["protocol"]["memory"] not in ("all", "same_object"):
        raise ConfigError(f"protocol.memory: expected 'all' or 'same_object', got {cfg['protocol']['memory']!r}")
    lk = cfg["likelihood"]
    if lk["reading"] not in _READINGS:
        raise ConfigError(f"likelihood.reading: expected one of {list(_READINGS)}, got {lk['reading']!r}")
    forms = list(lk["forms"])
    bad = [f for f in forms if f not in _FORMS] + ([] if lk["main"] in forms else [lk["main"]])
    if bad or not forms:
        raise ConfigError(f"likelihood.forms / likelihood.main: expected forms from {sorted(_FORMS)} with main among "
                          f"them, got forms={forms!r}, main={lk['main']!r}")
    data = cfg["data"]
    if data["source"] not in ("turntable", "washington"):
        raise ConfigError(f"data.source: expected 'turntable' or 'washington', got {data['source']!r}")
    root = data["root"]
    if root is not None and not (isinstance(root, str) and root):
        raise ConfigError(f"data.root: expected a folder path or null, got {root!r}")
    if data["source"] == "washington":
        from atgjax.data import WashingtonFormatError, scan_dataset

        if not root:
            raise ConfigError("data.root: required for data.source = 'washington' (the rgbd-dataset folder)")
        try:
            scan_dataset(root, categories=data["categories"], objects=data["objects"], strict=data["strict"])
        except (OSError, WashingtonFormatError, TypeError) as exc:
            raise ConfigError(f"data.root: {' '.join(str(exc).split())}") from None
    elif root is not None and Path(root).exists() and not Path(root).is_dir():
        raise ConfigError(f"data.root: {root!r} exists and is not a folder (the turntable set is written there)")
    fc = cfg["features"]
    if fc["weights"] is not None:
        from atgjax.vision import WeightsError, resolve_weights

        try:
            resolve_weights(fc["weights"], arch=fc["arch"], include_fc=False)
        except (WeightsError, FileNotFoundError, ValueError) as exc:
            raise ConfigError(f"features.weights: {' '.join(str(exc).split())}") from None
    return cfg


def _load_dataset(cfg: dict, out_dir: Path):
    """Find or generate the dataset; return (index records, focal_px, label, manifest or None)."""
    from atgjax.data import KINECT_FOCAL_PX, SIZES, generate_turntable, scan_dataset

    data = cfg["data"]
    manifest = None
    if data["source"] == "turntable":
        size = data["turntable"]["size"]
        if size not in SIZES:
            raise ValueError(f"data.turntable.size: expected one of {sorted(SIZES)}, got {size!r}")
        spec = dataclasses.replace(SIZES[size], **{
            k: tuple(v) if isinstance(v, list) else v for k, v in data["turntable"].items()
            if k != "size" and v is not None})
        spec = dataclasses.replace(spec, seed=int(spec.seed + cfg["seed"]))
        root = Path(data["root"]) if data["root"] else out_dir / "turntable_data"
        mpath = root / "turntable.json"
        if mpath.is_file():
            manifest = json.loads(mpath.read_text())
        wanted = json.loads(json.dumps(dataclasses.asdict(spec)))
        if manifest is None or manifest.get("spec") != wanted:
            manifest = generate_turntable(root, spec)
        focal = manifest["camera"]["focal_px"]
        full = (manifest["camera"]["width"], manifest["camera"]["height"])
        label = f"synthetic MuJoCo turntable ('{size}')"
    elif data["source"] == "washington":
        if not data["root"]:
            raise ValueError("data.root: required for data.source = 'washington' (the rgbd-dataset folder)")
        root = Path(data["root"])
        focal = KINECT_FOCAL_PX
        full = (cfg["camera"]["full_width_px"], cfg["camera"]["full_height_px"])
        label = "Washington RGB-D Objects"
    else:
        raise ValueError(f"data.source: expected 'turntable' or 'washington', got {data['source']!r}")
    if cfg["camera"]["focal_px"]:
        focal = float(cfg["camera"]["focal_px"])
    index = scan_dataset(root, categories=data["categories"], objects=data["objects"], strict=data["strict"])
    objects = index.objects()
    if data["max_objects"]:
        objects = objects[: int(data["max_objects"])]
    records = [r for r in index.records if r.object_id in objects]
    stride = int(data["label_stride"])
    if stride > 1:
        keep = []
        for key in sorted({(r.object_id, r.video) for r in records}):
            group = sorted((r for r in records if (r.object_id, r.video) == key), key=lambda r: r.frame)
            keep += group[::stride]
        records = sorted(keep, key=lambda r: (r.category, r.instance, r.video, r.frame))
    return records, float(focal), full, f"{label}, {len(objects)} objects", manifest


_FORMS = {"normalized": "normalized GGD", "kernel": "GGD kernel"}
_READINGS = {"scaled_difference": "eq. 3 as the scaled difference's density", "as_written": "eq. 3 as written"}
_FIT_RANGES = {"beta": (0.02, 2.0), "c_q": (1e-3, 1.0), "w_q": (1e-2, 1e2)}


def _method_name(form: str, fitted: bool, reading: str) -> str:
    if form == "normalized":
        return f"hier. CNN, normalized GGD ({'fitted β, C_q' if fitted else 'paper β, C_q'}; {_READINGS[reading]})"
    return f"hier. CNN, GGD kernel ({'fitted β, C_q, w_q' if fitted else 'paper β, C_q'})"


@functools.partial(jax.jit, static_argnums=0)
def _score_chunk(score_fn, params, obs_stack, memory):
    return jax.lax.map(lambda o: score_fn(params, o, memory), obs_stack)


def _score_all(score_fn, params, obs_aspects, memory, chunk: int):
    """(T, A) scores of every observation against the bank, `chunk` observations per call (bounded memory)."""
    params = {k: jnp.asarray(v, jnp.float32) for k, v in params.items()}
    rows = []
    for i in range(0, len(obs_aspects), chunk):
        part = obs_aspects[i:i + chunk]
        stack = jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *(part + [part[-1]] * (chunk - len(part))))
        rows.append(np.asarray(_score_chunk(score_fn, params, stack, memory))[: len(part)])
    return np.concatenate(rows, 0)


def _time_matching(score_fn, params, obs_aspect, memory, repeats: int = 5) -> float:
    """Median seconds to score one observation against the whole memory (warm, jitted)."""
    params = {k: jnp.asarray(v, jnp.float32) for k, v in params.items()}
    stack = jax.tree_util.tree_map(lambda x: x[None], obs_aspect)
    jax.block_until_ready(_score_chunk(score_fn, params, stack, memory))
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(_score_chunk(score_fn, params, stack, memory))
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def run_from_config(config: dict, out_dir, *, feature_fn=None) -> dict:
    """Run the study; write results.csv, summary.json, methods.png, matches.png into `out_dir`.

    Stages: dataset → features (the memory's and the test frames' aspects) → scores per likelihood form (and the
    fitted parameters) and baselines → per-method MAP estimates and errors → results.csv, pictures, summary.json.

    Args:
      config: a dict merged over `default_config()` (unknown keys raise KeyError).
      out_dir: output folder.
      feature_fn: hierarchical feature extractor override (tests); default `atgjax.vision.hierarchical_features`.

    Returns:
      The summary dict (also in summary.json), with a one-line "headline".
    """
    cfg = resolve_config(config)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    timings: dict = {}
    t_start = time.perf_counter()
    d = _prepare(cfg, out_dir, timings)
    _features(cfg, d, timings, feature_fn)
    scores, fitted_all = _likelihood_scores(cfg, d, timings)
    scores.update(_baseline_scores(cfg, d, timings))
    methods, rows, per_method_idx = _evaluate(cfg, d, scores)
    _write_results_csv(out_dir / "results.csv", rows)
    pictures = _pictures(cfg, d, methods, per_method_idx, out_dir)
    timings["total_s"] = time.perf_counter() - t_start
    summary = _summary(cfg, d, methods, fitted_all, timings, pictures)
    atomic_write_json(out_dir / "summary.json", summary)
    return summary


@dataclasses.dataclass
class _Data:
    """What the stages pass on: the split records, the prepared frames and their labels, then the features."""

    train: list
    test: list
    prepared: list
    angles: np.ndarray
    objects: np.ndarray
    videos: np.ndarray
    focal: float
    dataset_label: str
    manifest: dict | None
    params: dict | None = None
    identity: dict | None = None
    aspects: list | None = None
    feats: list | None = None

    @property
    def n_train(self) -> int:
        return len(self.train)

    def allowed(self, same_object: bool) -> np.ndarray:
        """(test, memory) which memory aspects a test frame may match."""
        te, tr = self.objects[self.n_train:], self.objects[:self.n_train]
        return (te[:, None] == tr[None, :]) if same_object else np.ones((len(self.test), self.n_train), bool)


def _prepare(cfg: dict, out_dir: Path, timings: dict) -> _Data:
    """The dataset's records split into memory (train) and test frames, loaded and prepared for the network."""
    from atgjax.data import load_frame
    from atgjax.studies.pose_features import prepare_frame

    t0 = time.perf_counter()
    records, focal, full_size, dataset_label, manifest = _load_dataset(cfg, out_dir)
    train, test = protocol.split_train_test(records)
    timings["dataset_s"] = time.perf_counter() - t0
    fc = cfg["features"]
    t0 = time.perf_counter()
    frames = [load_frame(r) for r in train + test]
    prepared = [prepare_frame(f, int(fc["input_size_px"]), focal_px=focal, full_size=full_size,
                              mask_dilate_px=int(fc["mask_dilate_px"])) for f in frames]
    timings["load_prepare_s"] = time.perf_counter() - t0
    return _Data(train, test, prepared, np.asarray([f.angle_deg for f in frames], np.float64),
                 np.asarray([r.object_id for r in train + test]), np.asarray([r.video for r in train + test]),
                 focal, dataset_label, manifest)


def _features(cfg: dict, d: _Data, timings: dict, feature_fn) -> None:
    """Every frame's aspect (hierarchical CNN features, 3-D points from depth) with the config's weights."""
    from atgjax.studies.pose_features import extract_aspects
    from atgjax.vision import resolve_weights

    fc = cfg["features"]
    want_fc7 = bool(cfg["baselines"]["global_cnn"] and cfg["baselines"]["fc7"])
    d.params, d.identity = resolve_weights(fc["weights"], arch=fc["arch"], include_fc=want_fc7)
    d.aspects, d.feats, feat_s = extract_aspects(d.params, d.prepared, n_per_layer=fc["n_per_layer"], arch=fc["arch"],
                                                 feature_fn=feature_fn, batch=int(fc["batch"]))
    timings["features_total_s"] = float(np.sum(feat_s))
    timings["features_first_frame_s"] = float(feat_s[0])
    timings["features_per_frame_s"] = float(np.median(feat_s[1:])) if len(feat_s) > 1 else float(feat_s[0])


def _likelihood_scores(cfg: dict, d: _Data, timings: dict) -> tuple[dict, dict]:
    """(test, memory) scores of every likelihood form at the paper's parameters and, when enabled, at parameters
    fitted on training views only. Returns (method name -> scores, form -> fitted parameters and history)."""
    from atgjax.studies.pose_fit import fit_positive_params, heldout_training_split
    from atgjax.studies.pose_kernel import likelihood_form

    lk, n_train = cfg["likelihood"], d.n_train
    forms, reading = list(lk["forms"]), lk["reading"]
    method_name = functools.partial(_method_name, reading=reading)
    obs = d.aspects[n_train:]
    chunk = int(cfg["protocol"]["match_chunk"])
    # form -> (score_fn(params, one observation, memory) -> (A,), paper params, memory)
    scorers = {form: likelihood_form(form, reading, d.aspects[:n_train], beta=lk["beta"], c_q=lk["c_q"], w_q=lk["w_q"])
               for form in forms}
    scores, fitted_all = {}, {}
    for form in forms:
        score_fn, init, memory = scorers[form]
        t0 = time.perf_counter()
        scores[method_name(form, False)] = _score_all(score_fn, init, obs, memory, chunk)
        timings[f"matching_total_{form}_s"] = time.perf_counter() - t0
        timings[f"matching_per_frame_{form}_s"] = _time_matching(score_fn, init, obs[0], memory)
    timings["matching_per_frame_s"] = timings[f"matching_per_frame_{lk['main']}_s"]
    timings["memory_aspects"] = n_train
    if not cfg["fit"]["enabled"]:
        return scores, fitted_all
    fit = cfg["fit"]
    same_obj = cfg["protocol"]["memory"] == "same_object"
    qidx, tgt, allow_q = heldout_training_split(d.videos[:n_train], d.objects[:n_train], d.angles[:n_train], same_obj)
    queries = jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *[d.aspects[i] for i in qidx])
    for form in forms:
        score_fn, init, memory = scorers[form]
        t0 = time.perf_counter()
        values, history = fit_positive_params(
            score_fn, init, queries, memory, tgt, allow_q, ranges=_FIT_RANGES, steps=int(fit["steps"]),
            learning_rate=float(fit["learning_rate"]), batch=int(fit["batch"]), seed=int(fit["seed"]) + int(cfg["seed"]))
        timings[f"fit_{form}_s"] = time.perf_counter() - t0
        fitted_all[form] = {**values, "loss_first": history["loss"][0] if history["loss"] else None,
                            "loss_last_5_mean": float(np.mean(history["loss"][-5:])) if history["loss"] else None,
                            "steps": int(fit["steps"]), "n_queries": int(len(qidx)), "history": history}
        scores[method_name(form, True)] = _score_all(score_fn, values, obs, memory, chunk)
    return scores, fitted_all


def _baseline_scores(cfg: dict, d: _Data, timings: dict) -> dict:
    """(test, memory) scores of the baselines: global CNN descriptors (cosine) and depth alone (L2)."""
    from atgjax.studies.pose_features import depth_descriptors, global_descriptors

    t0 = time.perf_counter()
    bl, n_train, scores = cfg["baselines"], d.n_train, {}
    if bl["global_cnn"]:
        desc = global_descriptors(d.params, d.prepared, arch=cfg["features"]["arch"], include_fc7=bool(bl["fc7"]))
        for name, v in desc.items():
            scores[f"global {name} NN (cosine)"] = v[n_train:] @ v[:n_train].T
    if bl["depth"]:
        dd = depth_descriptors(d.prepared, int(bl["depth_size_px"]))
        scores["depth-only NN (L2)"] = -np.linalg.norm(dd[n_train:, None, :] - dd[None, :n_train, :], axis=-1)
    timings["baselines_s"] = time.perf_counter() - t0
    return scores


def _evaluate(cfg: dict, d: _Data, scores: dict) -> tuple[dict, list, dict]:
    """Per method: the MAP memory aspect of every test frame, its angle error and the summary statistics, plus
    the chance reference. Returns (method -> summary, results.csv rows, method -> MAP indices)."""
    n_train = d.n_train
    tr_ang, te_ang = d.angles[:n_train], d.angles[n_train:]
    tr_obj, te_obj = d.objects[:n_train], d.objects[n_train:]
    allowed = d.allowed(cfg["protocol"]["memory"] == "same_object")
    methods, rows, per_method_idx = {}, [], {}
    for name, s in scores.items():
        idx, est = protocol.map_estimates(s, tr_ang, allowed)
        err = protocol.angular_error_deg(est, te_ang)
        summ = protocol.summarize_errors(err, te_obj)
        summ["instance_accuracy"] = float(np.mean(tr_obj[idx] == te_obj))
        methods[name] = summ
        per_method_idx[name] = idx
        for t in range(len(d.test)):
            rows.append([name, d.test[t].name, te_obj[t], f"{te_ang[t]:.3f}", f"{est[t]:.3f}", f"{err[t]:.3f}",
                         d.train[idx[t]].name, tr_obj[idx[t]]])
    chance = protocol.chance_errors(te_ang, te_obj, tr_ang, tr_obj, seed=int(cfg["seed"]),
                                    draws=int(cfg["baselines"]["chance_draws"]))
    methods["chance (random same-object aspect)"] = protocol.summarize_errors(chance, te_obj)
    return methods, rows, per_method_idx


def _write_results_csv(path: Path, rows: list) -> None:
    buf = io.StringIO()
    writer = csv.writer(buf)
    writer.writerow(["method", "frame", "object", "true_angle_deg", "estimated_angle_deg", "error_deg",
                     "map_aspect", "map_object"])
    writer.writerows(rows)
    atomic_write_text(path, buf.getvalue())


def _pictures(cfg: dict, d: _Data, methods: dict, per_method_idx: dict, out_dir: Path) -> dict:
    """methods.png (every method beside the paper's Table I) and matches.png (test frames beside the main
    method's MAP memory aspect, features drawn)."""
    from atgjax.studies.pose_plots import plot_matches, plot_methods

    n_train = d.n_train
    tr_ang, te_ang = d.angles[:n_train], d.angles[n_train:]
    main = _method_name(cfg["likelihood"]["main"], False, reading=cfg["likelihood"]["reading"])
    examples = []
    n_ex = int(cfg["output"]["n_match_examples"])
    for t in np.linspace(0, len(d.test) - 1, num=min(n_ex, len(d.test))).astype(int):
        m = int(per_method_idx[main][t])
        ho, hm = d.feats[n_train + t], d.feats[m]
        examples.append({
            "obs_rgb": d.prepared[n_train + t].rgb, "obs_uv": ho.uv, "obs_level": ho.level, "obs_valid": ho.valid,
            "obs_title": f"{d.test[t].name}: {te_ang[t]:.0f}°",
            "mem_rgb": d.prepared[m].rgb, "mem_uv": hm.uv, "mem_level": hm.level, "mem_valid": hm.valid,
            "mem_title": f"{d.train[m].name}: {tr_ang[m]:.0f}° (err {protocol.angular_error_deg(tr_ang[m], te_ang[t]):.0f}°)"})
    return {"methods": plot_methods(methods, out_dir / "methods.png", dataset_label=d.dataset_label),
            "matches": plot_matches(examples, out_dir / "matches.png")}


def _summary(cfg: dict, d: _Data, methods: dict, fitted_all: dict, timings: dict, pictures: dict) -> dict:
    from atgjax.studies.pose_plots import PAPER_TABLE_I

    lk, fc = cfg["likelihood"], cfg["features"]
    reading = lk["reading"]
    parts = []
    for form in lk["forms"]:
        m = methods[_method_name(form, False, reading=reading)]
        label = f"{_FORMS[form]} ({_READINGS[reading]})" if form == "normalized" else _FORMS[form]
        txt = f"{label} {m['median_deg']:.1f}° / {m['mean_deg']:.1f}°"
        if form in fitted_all:
            mf = methods[_method_name(form, True, reading=reading)]
            txt += f" (fitted: {mf['median_deg']:.1f}° / {mf['mean_deg']:.1f}°)"
        parts.append(txt)
    headline = (f"pose estimation ({d.dataset_label}, {len(d.test)} test frames), median / mean error: "
                + "; ".join(parts) + "; paper on real data 16.3° / 38.1°")
    return {
        "headline": headline,
        "dataset": {"label": d.dataset_label, "source": cfg["data"]["source"], "n_memory": d.n_train,
                    "n_test": len(d.test), "objects": sorted(set(d.objects.tolist())), "focal_px": d.focal,
                    "near_symmetric": [o["object_id"] for o in (d.manifest or {}).get("objects", [])
                                       if o.get("near_symmetric")]},
        "weights": d.identity,
        "protocol": {"memory": cfg["protocol"]["memory"], "train_videos": list(protocol.TRAIN_VIDEOS),
                     "test_videos": list(protocol.TEST_VIDEOS), "n_per_layer": list(fc["n_per_layer"]),
                     "location_descriptor": False},
        "methods": methods,
        "paper_table_i": {k: {"median_deg": v[0], "mean_deg": v[1]} for k, v in PAPER_TABLE_I.items()},
        "paper_note": "Table I numbers were measured by the paper's authors on the REAL Washington RGB-D dataset "
                      "with trained CaffeNet weights; they are listed for reference, not as a like-for-like comparison.",
        "likelihood": {"paper": {"beta": float(lk["beta"]), "c_q": float(lk["c_q"]), "w_q": float(lk["w_q"])},
                       "reading": reading, "main": lk["main"], "fitted": fitted_all,
                       "fit_note": "fitted on training views only (30° queries vs 60° memory and back); "
                                   "no test frame used"},
        "timings": timings,
        "device": jax.devices()[0].platform,
        "pictures": pictures,
        "config": cfg,
    }
