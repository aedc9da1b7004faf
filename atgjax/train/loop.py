"""`atgjax train CONFIG`: train the CaffeNet conv1–conv5 for view-consistent traced features, resumably.

Stages (each a short function): config → sampler + optimizer + state → resume from the checkpoint if any →
chunks of `log_every` jitted steps (`lax.scan`: sample a batch of view pairs on the device, loss, AdamW update)
→ log line + JSON log + loss plot, checkpoint every `checkpoint_every` steps → at `steps`, the weights file.

Determinism: the state carries the PRNG key; each step splits it, so step s always sees the same batch and a
run resumed from a checkpoint at step s continues exactly as the uninterrupted run (same parameters: tested on
the CPU; GPU reductions may differ in the last bits between programs). A checkpoint is only used with the config
it was written with (its fingerprint covers everything but the `run` section, which sets only how the run is cut
into pieces and logged).

Outputs in `out`: `checkpoint.npz` (params, optimizer state, step, key), `train_log.json` (config, segments with
device and wall time, one record per logged chunk), `loss.png`, and at the end `weights.npz` (atgjax format,
trained=True, provenance in its metadata; also written when `run.max_minutes` stops a run early, with the step
reached).
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import io
import json
import os
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct

from atgjax.train.checkpoint import load_checkpoint, save_checkpoint
from atgjax.train.data import PairConfig, PairSampler
from atgjax.train.losses import LossConfig, pair_batch_loss
from atgjax.utils.config import deep_merge
from atgjax.utils.io import atomic_write_bytes, atomic_write_json
from atgjax.utils.provenance import code_identity
from atgjax.vision.alexnet import init_params
from atgjax.vision.weights import save_params

METHOD = ("view-consistent AlexNet (CaffeNet conv1-conv5) trained from the seeded init on procedural view pairs "
          "with exact renderer correspondences: dense InfoNCE on L2-normalised conv5/conv4/conv3 activations + "
          "conv5 channel-rank consistency + VICReg variance hinge (atgjax.train)")


def default_config() -> dict:
    """Every knob of a training run (units in the key names). The YAML configs override these."""
    return {
        "experiment": "train_view_consistent",
        "seed": 0,  # init key = PRNGKey(seed) (the embedded untrained default at seed 0), data key from seed + 1
        "init": "untrained",  # start from the seeded init (the `untrained` weights)
        "steps": 2000,
        "batch_pairs": 32,
        "optimizer": {"learning_rate": 1e-4, "warmup_steps": 100, "weight_decay": 1e-4, "clip_norm": 1.0,
                      "b1": 0.9, "b2": 0.999},
        "data": {"image_size": 227},
        "loss": {},
        "run": {"log_every": 25, "checkpoint_every": 250, "max_minutes": None, "stop_at_step": None,
                "plot": True, "progress": True},
    }


def resolve_config(config: dict) -> dict:
    """`config` merged over `default_config()` (unknown keys raise), data/loss sections checked."""
    cfg = deep_merge(default_config(), {k: v for k, v in config.items() if k not in ("data", "loss")})
    cfg["data"] = {**default_config()["data"], **config.get("data", {})}
    cfg["loss"] = dict(config.get("loss", {}))
    PairConfig.from_dict(cfg["data"])
    LossConfig.from_dict(cfg["loss"])
    if cfg["init"] != "untrained":
        raise ValueError(f"init: only 'untrained' (the seeded init) is supported, got {cfg['init']!r}")
    for key in ("steps", "batch_pairs"):
        if int(cfg[key]) < 1:
            raise ValueError(f"{key}: expected a positive integer, got {cfg[key]!r}")
    run = cfg["run"]
    if int(run["log_every"]) < 1 or int(run["checkpoint_every"]) % int(run["log_every"]):
        raise ValueError(f"run.checkpoint_every ({run['checkpoint_every']}) must be a positive multiple of "
                         f"run.log_every ({run['log_every']})")
    return cfg


def fingerprint(cfg: dict) -> str:
    """SHA-256 (16 hex) of everything that changes the trained parameters (the config less its `run` section)."""
    core = {k: v for k, v in cfg.items() if k != "run"}
    return hashlib.sha256(json.dumps(core, sort_keys=True, default=str).encode()).hexdigest()[:16]


@struct.dataclass
class TrainState:
    """params: the AlexNet conv dict; opt_state: optax state; step: () int32; key: (2,) uint32 PRNG key."""

    params: dict
    opt_state: object
    step: jnp.ndarray
    key: jnp.ndarray


def make_optimizer(cfg: dict) -> optax.GradientTransformation:
    """Global-norm clipping, then AdamW with a linear warm-up and cosine decay to 10 % of the peak rate."""
    o = cfg["optimizer"]
    schedule = optax.warmup_cosine_decay_schedule(0.0, float(o["learning_rate"]), int(o["warmup_steps"]),
                                                  max(int(cfg["steps"]), int(o["warmup_steps"]) + 1),
                                                  end_value=0.1 * float(o["learning_rate"]))
    return optax.chain(optax.clip_by_global_norm(float(o["clip_norm"])),
                       optax.adamw(schedule, b1=float(o["b1"]), b2=float(o["b2"]),
                                   weight_decay=float(o["weight_decay"])))


def initial_state(cfg: dict, optimizer) -> TrainState:
    params = init_params(jax.random.PRNGKey(int(cfg["seed"])), "caffenet", include_fc=False)
    return TrainState(params=params, opt_state=optimizer.init(params), step=jnp.zeros((), jnp.int32),
                      key=jax.random.PRNGKey(int(cfg["seed"]) + 1))


def make_chunk(sampler: PairSampler, loss_cfg: LossConfig, optimizer, batch_pairs: int, n_steps: int):
    """Jitted `chunk(state) -> (state, metrics)`: `n_steps` training steps in one `lax.scan`; metrics (n_steps,)."""

    def step(state: TrainState, _):
        key, sub = jax.random.split(state.key)
        batch = sampler._sample_batch(sub, batch_pairs)
        (_, metrics), grads = jax.value_and_grad(pair_batch_loss, has_aux=True)(state.params, batch, loss_cfg)
        updates, opt_state = optimizer.update(grads, state.opt_state, state.params)
        params = optax.apply_updates(state.params, updates)
        metrics["grad_norm"] = jnp.sqrt(sum(jnp.sum(jnp.square(g)) for g in jax.tree_util.tree_leaves(grads)))
        return TrainState(params=params, opt_state=opt_state, step=state.step + 1, key=key), metrics

    @jax.jit
    def chunk(state):
        return jax.lax.scan(step, state, None, length=n_steps)

    return chunk


def _device_name() -> str:
    d = jax.devices()[0]
    return d.platform if d.platform == "cpu" else d.device_kind


def _plot(path: Path, records: list[dict]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    steps = [r["step"] for r in records]
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    axes[0].plot(steps, [r["loss"] for r in records], label="total")
    for layer in ("conv5", "conv4", "conv3"):
        axes[0].plot(steps, [r[f"nce_{layer}"] for r in records], label=f"InfoNCE {layer}", lw=0.8)
    axes[0].plot(steps, [r["rank"] for r in records], label="rank KL", lw=0.8)
    axes[0].set_xlabel("step"), axes[0].set_ylabel("loss"), axes[0].legend(fontsize=7)
    for layer in ("conv5", "conv4", "conv3"):
        axes[1].plot(steps, [r[f"acc_{layer}"] for r in records], label=f"cell match {layer}")
    axes[1].plot(steps, [r["top3_overlap"] for r in records], label="conv5 top-3 overlap")
    axes[1].set_xlabel("step"), axes[1].set_ylim(0, 1), axes[1].legend(fontsize=7)
    fig.suptitle("atgjax train: view-consistent AlexNet (training batches)", fontsize=9)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    atomic_write_bytes(path, buf.getvalue())


def _load_log(path: Path, fp: str, step: int) -> dict | None:
    if not path.is_file():
        return None
    log = json.loads(path.read_text())
    if log.get("fingerprint") != fp:
        return None
    log["records"] = [r for r in log["records"] if r["step"] <= step]  # drop records past the checkpoint
    return log


def _git_sha() -> str | None:
    """The checkout's commit, with "+uncommitted" when atgjax/ or configs/ have uncommitted edits; on a machine
    without the git history (the device machine) $ATGJAX_GIT_SHA as the caller passed it."""
    sha = code_identity()["git_sha"]
    if not sha:
        return os.environ.get("ATGJAX_GIT_SHA") or None
    import subprocess

    root = Path(__file__).resolve().parents[2]
    try:
        dirty = subprocess.run(["git", "status", "--porcelain", "--", "atgjax", "configs"], capture_output=True,
                               text=True, timeout=5, cwd=root).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        dirty = ""
    return f"{sha}+uncommitted" if dirty else sha


def export_weights(out: Path, cfg: dict, state: TrainState, log: dict) -> Path:
    """Write `weights.npz` (atgjax format, trained=True) with the run's provenance in its metadata."""
    last = log["records"][-1] if log["records"] else {}
    provenance = {
        "method": METHOD,
        "loss": LossConfig.from_dict(cfg["loss"]).__dict__,
        "data": {**PairConfig.from_dict(cfg["data"]).__dict__, "data_key": f"PRNGKey({int(cfg['seed']) + 1})",
                 "objects": "procedural (atgjax.sim.procedural), none of the studies' objects or poses"},
        "init": f"untrained seeded He init, PRNGKey({int(cfg['seed'])})",
        "steps": int(state.step), "planned_steps": int(cfg["steps"]), "batch_pairs": int(cfg["batch_pairs"]),
        "optimizer": cfg["optimizer"],
        "config_fingerprint": log["fingerprint"],
        "commit": _git_sha(), "commit_at_start": log.get("commit"),
        "devices": sorted({s["device"] for s in log["segments"]}),
        "train_wall_s": round(sum(s["wall_s"] for s in log["segments"]), 1),
        "date": _dt.date.today().isoformat(),
        "final_metrics": {k: last[k] for k in sorted(last) if k != "step"},
    }
    note = (f"view-consistent weights trained in simulation ({int(state.step)} steps x {cfg['batch_pairs']} pairs, "
            f"{', '.join(provenance['devices'])}); see provenance")
    params = jax.tree_util.tree_map(np.asarray, state.params)
    return save_params(out / "weights.npz", params, "caffenet", trained=True, note=note, provenance=provenance)


def train(config: dict, out, *, quiet: bool = False) -> dict:
    """Run (or continue) a training run; returns a summary dict (step, done, paths, last metrics).

    Args:
      config: the run's config (merged over `default_config()`); out: output folder (checkpoint, log, plot,
        weights); quiet: no progress lines.

    Raises:
      ValueError: a bad config, or a checkpoint in `out` written with another config (use another folder).
    """
    cfg = resolve_config(config)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    fp = fingerprint(cfg)
    run = cfg["run"]
    say = (lambda *a: None) if quiet or not run["progress"] else (lambda *a: print(*a, file=sys.stderr, flush=True))

    sampler = PairSampler(PairConfig.from_dict(cfg["data"]))
    loss_cfg = LossConfig.from_dict(cfg["loss"])
    optimizer = make_optimizer(cfg)
    state = initial_state(cfg, optimizer)
    ckpt = out / "checkpoint.npz"
    if ckpt.is_file():
        state, meta = load_checkpoint(ckpt, state)
        if meta.get("fingerprint") != fp:
            raise ValueError(f"out: {ckpt} was written with another config (fingerprint {meta.get('fingerprint')} "
                             f"vs {fp}); use another --out folder or delete it")
        say(f"atgjax train: resuming from {ckpt} at step {int(state.step)}")
    log_path = out / "train_log.json"
    log = _load_log(log_path, fp, int(state.step)) or {
        "experiment": cfg["experiment"], "fingerprint": fp, "config": cfg, "commit": _git_sha(), "segments": [],
        "records": []}
    total = int(cfg["steps"])
    stop = min(total, int(run["stop_at_step"])) if run["stop_at_step"] is not None else total
    every, ck_every = int(run["log_every"]), int(run["checkpoint_every"])
    deadline = None if run["max_minutes"] is None else time.monotonic() + 60.0 * float(run["max_minutes"])
    segment = {"device": _device_name(), "start_step": int(state.step), "end_step": int(state.step), "wall_s": 0.0,
               "date": _dt.datetime.now().isoformat(timespec="seconds")}
    log["segments"].append(segment)
    chunks = {}
    t0 = time.monotonic()
    t_chunk = t0
    out_of_time = False
    while int(state.step) < stop:
        n = min(every, stop - int(state.step))
        if n not in chunks:
            chunks[n] = make_chunk(sampler, loss_cfg, optimizer, int(cfg["batch_pairs"]), n)
        state, metrics = chunks[n](state)
        metrics = jax.tree_util.tree_map(lambda x: float(np.mean(np.asarray(x))), metrics)
        step = int(state.step)
        now = time.monotonic()
        rec = {"step": step, **{k: round(v, 5) for k, v in metrics.items()}, "wall_s": round(now - t0, 2)}
        log["records"].append(rec)
        rate = n / max(now - t_chunk, 1e-9)
        t_chunk = now
        say(f"[train] step {step}/{total}  loss {rec['loss']:.4f}  nce5 {rec['nce_conv5']:.3f}  "
            f"acc5 {rec['acc_conv5']:.2f}  acc4 {rec['acc_conv4']:.2f}  top3 {rec['top3_overlap']:.2f}  "
            f"rank {rec['rank']:.3f}  {rate:.1f} steps/s")
        out_of_time = deadline is not None and now > deadline
        if step % ck_every == 0 or step >= stop or out_of_time:
            segment["end_step"], segment["wall_s"] = step, round(time.monotonic() - t0, 2)
            save_checkpoint(ckpt, state, {"step": step, "fingerprint": fp, "experiment": cfg["experiment"]})
            atomic_write_json(log_path, log)
            if run["plot"]:
                _plot(out / "loss.png", log["records"])
        if out_of_time:
            say(f"atgjax train: run.max_minutes reached at step {step}; run again to continue")
            break
    segment["end_step"], segment["wall_s"] = int(state.step), round(time.monotonic() - t0, 2)
    atomic_write_json(log_path, log)
    done = int(state.step) >= total
    weights = None
    if done or out_of_time:  # a run cut by its time budget still leaves usable weights (provenance says the step)
        weights = export_weights(out, cfg, state, log)
        say(f"atgjax train: {'done' if done else 'stopped'} at step {int(state.step)}/{total}; weights {weights}")
    return {"step": int(state.step), "done": done, "out": str(out),
            "weights": None if weights is None else str(weights), "checkpoint": str(ckpt),
            "last": log["records"][-1] if log["records"] else None, "params": state.params}


__all__ = ["METHOD", "TrainState", "default_config", "fingerprint", "make_optimizer", "resolve_config", "train"]
