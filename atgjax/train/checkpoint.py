"""Atomic, pickle-free checkpoints of a training state pytree (params + optimizer state + step + PRNG key).

A checkpoint is an index `.npz` (`path`) holding a `__meta__` JSON entry (step, the config fingerprint, anything
the caller adds, and the list of its parts) plus part files `<stem>.s<step>.p<k>.npz` beside it, each at most
`max_part_bytes` (the device machine returns files of at most 16 MiB), whose arrays are the state's leaves keyed
by their pytree path (`jax.tree_util.keystr`). The parts are written first and the index last, each atomically, so
an interruption leaves the previous checkpoint intact; parts no index refers to are then removed.
Loading fills a *template* state of the same structure (built from the same config), checking that every path is
present with the template's shape and dtype: a checkpoint of another model or optimizer is an error, never a
silent partial load.
"""

from __future__ import annotations

import json
from pathlib import Path

import jax
import numpy as np

from atgjax.utils.io import atomic_savez

_META = "__meta__"


class CheckpointError(ValueError):
    """A checkpoint does not fit the state it should restore (missing paths, shapes, dtypes) or is unreadable."""


def _flat(state) -> dict[str, object]:
    leaves, _ = jax.tree_util.tree_flatten_with_path(state)
    return {jax.tree_util.keystr(path): leaf for path, leaf in leaves}


MAX_PART_BYTES = 12 << 20


def _meta_array(meta: dict) -> np.ndarray:
    return np.frombuffer(json.dumps(meta, sort_keys=True).encode("utf-8"), np.uint8)


def save_checkpoint(path, state, meta: dict, max_part_bytes: int = MAX_PART_BYTES) -> Path:
    """Write `state` (any pytree of arrays) and `meta` (JSON-able) as the checkpoint `path` (.npz; see the module
    docstring). Returns the index path."""
    path = Path(path)
    arrays = {key: np.asarray(leaf) for key, leaf in _flat(state).items()}
    if _META in arrays:
        raise ValueError(f"state: a leaf path collides with the reserved key {_META!r}")
    parts, current, size = [], {}, 0
    for key, arr in arrays.items():
        if current and size + arr.nbytes > max_part_bytes:
            parts.append(current)
            current, size = {}, 0
        current[key] = arr
        size += arr.nbytes
    parts.append(current)
    tag = f"s{int(meta.get('step', 0))}"
    names = [f"{path.stem}.{tag}.p{k}.npz" for k in range(len(parts))]
    for name, part in zip(names, parts):
        atomic_savez(path.parent / name, part)
    atomic_savez(path, {_META: _meta_array({**meta, "parts": names})})
    for old in path.parent.glob(f"{path.stem}.s*.p*.npz"):
        if old.name not in names:
            old.unlink(missing_ok=True)
    return path


def _read(path: Path) -> dict:
    try:
        with np.load(path, allow_pickle=False) as f:
            return {k: np.array(f[k]) for k in f.files}
    except Exception as e:  # BadZipFile, ValueError, OSError, zlib errors
        raise CheckpointError(f"{path}: unreadable checkpoint: {type(e).__name__}: {e}") from None


def load_checkpoint(path, template):
    """Restore a state shaped like `template` from `path`; returns (state, meta).

    Raises:
      FileNotFoundError: no such file.
      CheckpointError (ValueError): unreadable file, or paths / shapes / dtypes that differ from the template's.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint: no such file {str(path)!r}")
    index = _read(path)
    if _META not in index:
        raise CheckpointError(f"{path}: no {_META!r} entry (not an atgjax training checkpoint)")
    meta = json.loads(index.pop(_META).tobytes().decode("utf-8"))
    arrays = dict(index)
    for name in meta.pop("parts", []):
        part = path.parent / name
        if not part.is_file():
            raise CheckpointError(f"{path}: its part {name} is missing (copy every {path.stem}.s*.p*.npz with it)")
        arrays.update(_read(part))
    leaves, treedef = jax.tree_util.tree_flatten_with_path(template)
    keys = [jax.tree_util.keystr(p) for p, _ in leaves]
    missing = sorted(set(keys) - set(arrays))
    extra = sorted(set(arrays) - set(keys))
    if missing or extra:
        raise CheckpointError(f"{path}: does not fit this training state: missing {missing[:4]}, unexpected "
                              f"{extra[:4]} (another model, optimizer or config?)")
    out = []
    for key, (_, leaf) in zip(keys, leaves):
        arr = arrays[key]
        want = np.asarray(leaf)
        if arr.shape != want.shape or arr.dtype != want.dtype:
            raise CheckpointError(f"{path}: {key} is {arr.dtype}{list(arr.shape)}, the state expects "
                                  f"{want.dtype}{list(want.shape)}")
        out.append(arr)
    return jax.tree_util.tree_unflatten(treedef, [jax.numpy.asarray(a) for a in out]), meta


__all__ = ["CheckpointError", "MAX_PART_BYTES", "load_checkpoint", "save_checkpoint"]
