"""`AspectBank`: a fixed-capacity memory of aspects (padded arrays + `valid`), tagged by ATG and node id.

Changing the contents (add / replace / remove a slot) runs one jitted slot write whose shapes depend only
on the capacity, so it never recompiles; the likelihood over the bank does not recompile either.
"""

from __future__ import annotations

from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from atgjax.aspects.aspect import (
    MAX_FILTER_INDEX,
    Aspect,
    Descriptors,
    _float_dtype,
    decode_keys,
    describe,
    encode_keys,
    level_from_ids,
)


@struct.dataclass
class AspectBank:
    """Fixed-capacity aspect memory. C = capacity, K = features per slot, F robot frames, P proprio frames.

    Attributes:
      slots: `Descriptors` with the bank axis LAST: keys (K, C), feat (K, 4, C), location (F, C),
        location_valid (F, C), force (3, C), force_valid (C,), proprio (P, 3, C), proprio_valid (P, C)
        (precomputed once per slot; bank-last so the likelihood vectorizes over slots; the pose
        descriptor is computed on the fly in the likelihood).
      centroid: (C, 3) feature centroid, camera frame, metres.
      frames_xyz: (C, F, 3) robot frames, camera frame.  frames_valid: (C, F) bool.
      atg_id: (C,) int32 ATG each slot belongs to (-1 = none).
      node_id: (C,) int32 node of that ATG (-1 = none).
      valid: (C,) bool slot in use.
    """

    slots: Descriptors
    centroid: jnp.ndarray
    frames_xyz: jnp.ndarray
    frames_valid: jnp.ndarray
    atg_id: jnp.ndarray
    node_id: jnp.ndarray
    valid: jnp.ndarray

    @property
    def capacity(self) -> int:
        return self.valid.shape[0]

    @property
    def num_features(self) -> int:
        return self.slots.keys.shape[0]

    @property
    def num_frames(self) -> int:
        return self.frames_xyz.shape[1]

    @property
    def num_proprio(self) -> int:
        return self.slots.proprio.shape[0]

    @property
    def num_valid(self) -> int:
        """Number of slots in use (host value)."""
        return int(np.asarray(self.valid).sum())

    # ------------------------------------------------------------------ construction

    @classmethod
    def empty(cls, capacity: int, num_features: int, num_frames: int = 0, num_proprio: int = 0) -> "AspectBank":
        """An empty bank (every slot invalid)."""
        for name, v, lo in (("capacity", capacity, 1), ("num_features", num_features, 1),
                            ("num_frames", num_frames, 0), ("num_proprio", num_proprio, 0)):
            if not isinstance(v, (int, np.integer)) or v < lo:
                raise ValueError(f"{name}: expected an int >= {lo}, got {v!r}")
        c, k, f, p = int(capacity), int(num_features), int(num_frames), int(num_proprio)
        fdt = _float_dtype()
        slots = Descriptors(
            keys=jnp.full((k, c), -1, jnp.int32), feat=jnp.zeros((k, 4, c), fdt),
            location=jnp.zeros((f, c), fdt), location_valid=jnp.zeros((f, c), bool),
            force=jnp.zeros((3, c), fdt), force_valid=jnp.zeros((c,), bool),
            proprio=jnp.zeros((p, 3, c), fdt), proprio_valid=jnp.zeros((p, c), bool))
        return cls(slots=slots, centroid=jnp.zeros((c, 3), fdt), frames_xyz=jnp.zeros((c, f, 3), fdt),
                   frames_valid=jnp.zeros((c, f), bool), atg_id=jnp.full((c,), -1, jnp.int32),
                   node_id=jnp.full((c,), -1, jnp.int32), valid=jnp.zeros((c,), bool))

    @classmethod
    def from_aspects(cls, aspects: Sequence[Aspect], capacity: int, atg_ids=None, node_ids=None,
                     num_features: int | None = None) -> "AspectBank":
        """Stack aspects into slots 0..n-1 of a bank of `capacity` slots (host-side, one transfer).

        Args:
          aspects: sequence of unbatched `Aspect`s with equal F and P (K may differ; padded).
          capacity: number of slots C >= len(aspects).
          atg_ids, node_ids: (n,) ints tagging each aspect (default -1).
          num_features: slot width K (default: the largest aspect's K).

        Raises:
          ValueError: too many aspects for `capacity`, mismatched F/P, K above `num_features`, tags of
          the wrong length. TypeError: a non-Aspect entry.
        """
        aspects = list(aspects)
        n = len(aspects)
        if not isinstance(capacity, (int, np.integer)) or capacity < 1:
            raise ValueError(f"capacity: expected an int >= 1, got {capacity!r}")
        if n > capacity:
            raise ValueError(f"aspects: {n} aspects do not fit a bank of capacity {capacity}")
        for i, a in enumerate(aspects):
            if not isinstance(a, Aspect) or a.ids.ndim != 2:
                raise TypeError(f"aspects[{i}]: expected an unbatched Aspect, got {type(a).__name__}")
        if n == 0 and num_features is None:
            raise ValueError("num_features: required when `aspects` is empty")
        k = max(a.num_features for a in aspects) if num_features is None else int(num_features)
        f = aspects[0].num_frames if n else 0
        p = aspects[0].num_proprio if n else 0
        for i, a in enumerate(aspects):
            if a.num_frames != f or a.num_proprio != p:
                raise ValueError(f"aspects[{i}]: has {a.num_frames} robot frames / {a.num_proprio} proprio frames, "
                                 f"aspects[0] has {f} / {p}")
            if a.num_features > k:
                raise ValueError(f"aspects[{i}]: has {a.num_features} features, more than num_features={k}")
        if n == 0:
            return cls.empty(capacity, k, f, p)
        padded = [_pad_aspect(a, k) for a in aspects]
        stacked = jax.tree.map(lambda *xs: np.stack([np.asarray(x) for x in xs]), *padded)
        return cls.from_stacked(stacked, capacity, atg_ids, node_ids, _checked=True)

    @classmethod
    def from_stacked(cls, aspects: Aspect, capacity: int, atg_ids=None, node_ids=None, *,
                     _checked: bool = False) -> "AspectBank":
        """Bank from a stack of n aspects (an `Aspect` whose fields have a leading (n,) axis), host-side.

        The fast path for large banks (10^5 slots): fields may be NumPy arrays; they are checked in bulk
        (shapes, NaN/inf in valid entries, ids range, unique valid tuples per aspect).

        Raises:
          ValueError / TypeError naming the field, as `from_aspects`.
        """
        if not isinstance(aspects, Aspect):
            raise TypeError(f"aspects: expected a stacked Aspect, got {type(aspects).__name__}")
        if not isinstance(capacity, (int, np.integer)) or capacity < 1:
            raise ValueError(f"capacity: expected an int >= 1, got {capacity!r}")
        a = jax.tree.map(np.asarray, aspects)
        if a.ids.ndim != 3 or a.ids.shape[-1] != 3:
            raise ValueError(f"aspects.ids: expected shape (n, K, 3), got {a.ids.shape}")
        n, k = a.ids.shape[:2]
        if n > capacity:
            raise ValueError(f"aspects: {n} aspects do not fit a bank of capacity {capacity}")
        if not _checked:
            _check_stacked(a, n, k)
        f, p = a.frames_xyz.shape[1], a.proprio.shape[1]
        tags = []
        for name, t in (("atg_ids", atg_ids), ("node_ids", node_ids)):
            t = np.full((n,), -1, np.int32) if t is None else np.asarray(t, np.int32).reshape(-1)
            if t.shape != (n,):
                raise ValueError(f"{name}: expected {n} entries (one per aspect), got {t.shape[0]}")
            tags.append(t)
        bank = cls.empty(capacity, k, f, p)
        if n == 0:
            return bank
        rows = _stacked_rows(jax.tree.map(jnp.asarray, a))
        pad = capacity - n

        def fill(full, new, axis=0):
            new = jnp.asarray(new, full.dtype)
            rest = jax.lax.slice_in_dim(full, n, full.shape[axis], axis=axis)
            return jnp.concatenate([new, rest], axis=axis) if pad else new

        slots, centroid, frames_xyz, frames_valid = rows
        return bank.replace(
            slots=jax.tree.map(lambda full, new: fill(full, new, full.ndim - 1), bank.slots, slots), centroid=fill(bank.centroid, centroid),
            frames_xyz=fill(bank.frames_xyz, frames_xyz), frames_valid=fill(bank.frames_valid, frames_valid),
            atg_id=fill(bank.atg_id, tags[0]), node_id=fill(bank.node_id, tags[1]),
            valid=fill(bank.valid, np.ones((n,), bool)))

    # ------------------------------------------------------------------ functional updates

    def _check_index(self, index) -> int:
        if not isinstance(index, (int, np.integer)) or isinstance(index, bool):
            raise TypeError(f"index: expected an int, got {type(index).__name__}")
        if not 0 <= index < self.capacity:
            raise ValueError(f"index: expected 0 <= index < capacity={self.capacity}, got {index}")
        return int(index)

    def _check_aspect(self, aspect) -> Aspect:
        if not isinstance(aspect, Aspect) or aspect.ids.ndim != 2:
            raise TypeError(f"aspect: expected an unbatched Aspect, got {type(aspect).__name__}")
        if aspect.num_frames != self.num_frames or aspect.num_proprio != self.num_proprio:
            raise ValueError(f"aspect: has {aspect.num_frames} robot frames / {aspect.num_proprio} proprio "
                             f"frames, the bank has {self.num_frames} / {self.num_proprio}")
        if aspect.num_features > self.num_features:
            raise ValueError(f"aspect: has {aspect.num_features} features, the bank's slots hold {self.num_features}")
        return _pad_aspect(aspect, self.num_features)

    def set_slot(self, index: int, aspect: Aspect, atg_id: int = -1, node_id: int = -1) -> "AspectBank":
        """A new bank with slot `index` holding `aspect` (tagged `atg_id`, `node_id`); never recompiles."""
        index = self._check_index(index)
        aspect = self._check_aspect(aspect)
        return _write_slot(self, jnp.asarray(index, jnp.int32), aspect, jnp.asarray(atg_id, jnp.int32),
                           jnp.asarray(node_id, jnp.int32), jnp.asarray(True))

    def _replace(self, *args, **fields) -> "AspectBank":
        """`bank.replace(index, aspect, atg_id=-1, node_id=-1)`: functional slot write (as `set_slot`).

        Without positional arguments (`bank.replace(valid=...)`) it is `dataclasses.replace`.
        """
        if not args:
            import dataclasses

            return dataclasses.replace(self, **fields)
        return self.set_slot(*args, **fields)

    def add(self, aspect: Aspect, atg_id: int = -1, node_id: int = -1) -> tuple["AspectBank", int]:
        """Write `aspect` into the first empty slot. Returns (new bank, slot index).

        Raises:
          ValueError: the bank is full.
        """
        free = np.flatnonzero(~np.asarray(self.valid))
        if free.size == 0:
            raise ValueError(f"bank: full (capacity {self.capacity}); build a larger one or replace a slot")
        index = int(free[0])
        return self.set_slot(index, aspect, atg_id, node_id), index

    def remove(self, index: int) -> "AspectBank":
        """A new bank with slot `index` emptied."""
        index = self._check_index(index)
        return _clear_slot(self, jnp.asarray(index, jnp.int32))

    def get(self, index: int) -> Aspect:
        """The aspect stored in slot `index` (K = the bank's slot width)."""
        index = self._check_index(index)
        s = jax.tree.map(lambda x: x[..., index], self.slots)
        ids, valid = decode_keys(s.keys)
        return Aspect(ids=ids, level=jnp.where(valid, level_from_ids(ids), 0), response=s.feat[:, 0],
                      xyz=s.feat[:, 1:], valid=valid, centroid=self.centroid[index],
                      frames_xyz=self.frames_xyz[index], frames_valid=self.frames_valid[index],
                      force=s.force, force_valid=s.force_valid, proprio=s.proprio,
                      proprio_valid=s.proprio_valid)


# flax.struct.dataclass installs its own `replace` (= dataclasses.replace); ours keeps that behaviour for
# keyword-only calls and adds the slot write of the AspectBank contract.
AspectBank.replace = AspectBank._replace


def _pad_aspect(a: Aspect, k: int) -> Aspect:
    """Pad an aspect's feature axis to K = k with invalid features (host-side)."""
    extra = k - a.num_features
    if extra == 0:
        return a

    def pad(x, value=0):
        widths = [(0, extra)] + [(0, 0)] * (x.ndim - 1)
        return jnp.pad(x, widths, constant_values=value)

    return a.replace(ids=pad(a.ids, -1), level=pad(a.level), response=pad(a.response), xyz=pad(a.xyz),
                     valid=pad(a.valid, False))


def _check_stacked(a: Aspect, n: int, k: int) -> None:
    """Bulk host checks of a stacked aspect (NumPy fields)."""
    want = {"level": (n, k), "response": (n, k), "xyz": (n, k, 3), "valid": (n, k), "centroid": (n, 3),
            "force": (n, 3), "force_valid": (n,)}
    for name, shape in want.items():
        got = getattr(a, name).shape
        if got != shape:
            raise ValueError(f"aspects.{name}: expected shape {shape}, got {got}")
    f, p = a.frames_xyz.shape[1], a.proprio.shape[1]
    for name, shape in (("frames_xyz", (n, f, 3)), ("frames_valid", (n, f)), ("proprio", (n, p, 3)),
                        ("proprio_valid", (n, p))):
        if getattr(a, name).shape != shape:
            raise ValueError(f"aspects.{name}: expected shape {shape}, got {getattr(a, name).shape}")
    v = a.valid.astype(bool)
    if not np.all(np.isfinite(a.xyz) | ~v[..., None]):
        raise ValueError("aspects.xyz: found NaN or inf in a valid feature")
    if not np.all(np.isfinite(a.response) | ~v):
        raise ValueError("aspects.response: found NaN or inf in a valid feature")
    if a.ids.size and (a.ids.min() < -1 or a.ids.max() > MAX_FILTER_INDEX):
        raise ValueError(f"aspects.ids: filter indices must lie in [-1, {MAX_FILTER_INDEX}]")
    if np.any(v & (a.ids[..., 0] < 0)):
        raise ValueError("aspects.ids: a valid feature has f5 = -1")
    keys = np.sort(np.where(v, np.asarray(encode_keys(a.ids, v)), -1 - np.arange(k)[None, :]), axis=1)
    if np.any(keys[:, 1:] == keys[:, :-1]):
        raise ValueError("aspects.ids: valid feature tuples must be unique within each aspect")


def _slot_rows(a: Aspect):
    return describe(a), a.centroid, jnp.where(a.frames_valid[:, None], a.frames_xyz, 0.0), a.frames_valid


@jax.jit
def _stacked_rows(a: Aspect):
    slots, centroid, frames_xyz, frames_valid = jax.vmap(_slot_rows)(a)
    return jax.tree.map(lambda v: jnp.moveaxis(v, 0, -1), slots), centroid, frames_xyz, frames_valid


@jax.jit
def _write_slot(bank: AspectBank, index, aspect: Aspect, atg_id, node_id, valid):
    slots, centroid, frames_xyz, frames_valid = _slot_rows(aspect)
    put = lambda full, row: full.at[index].set(row.astype(full.dtype))  # noqa: E731
    put_last = lambda full, row: full.at[..., index].set(row.astype(full.dtype))  # noqa: E731
    return AspectBank(
        slots=jax.tree.map(put_last, bank.slots, slots), centroid=put(bank.centroid, centroid),
        frames_xyz=put(bank.frames_xyz, frames_xyz), frames_valid=put(bank.frames_valid, frames_valid),
        atg_id=put(bank.atg_id, atg_id), node_id=put(bank.node_id, node_id), valid=put(bank.valid, valid))


@jax.jit
def _clear_slot(bank: AspectBank, index):
    def clear(full, value, last):
        return full.at[..., index].set(value) if last else full.at[index].set(value)

    return AspectBank(
        slots=jax.tree.map(lambda v: clear(v, jnp.asarray(-1 if v.dtype == jnp.int32 else 0).astype(v.dtype), True),
                           bank.slots),
        centroid=clear(bank.centroid, 0, False), frames_xyz=clear(bank.frames_xyz, 0, False),
        frames_valid=clear(bank.frames_valid, False, False), atg_id=clear(bank.atg_id, -1, False),
        node_id=clear(bank.node_id, -1, False), valid=clear(bank.valid, False, False))
