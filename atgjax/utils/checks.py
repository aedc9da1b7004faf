"""Host-boundary input checks: errors name the argument, what it was, and what was expected."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


def _shape_str(shape: Sequence[int | None]) -> str:
    return "(" + ", ".join("*" if s is None else str(s) for s in shape) + ("," if len(shape) == 1 else "") + ")"


def check_array(
    name: str,
    x,
    *,
    ndim: int | None = None,
    shape: Sequence[int | None] | None = None,
    dtype_kind: str | None = None,
    finite: bool = False,
):
    """Check an array argument and raise a clear error if it does not fit.

    Args:
      name: the argument's name, used in the message.
      x: the value (anything with `.shape` and `.dtype`).
      ndim: required number of dimensions.
      shape: required shape; `None` entries match any size.
      dtype_kind: allowed NumPy dtype kinds, e.g. "f" (float), "iu" (integers), "b" (bool), "fiub".
      finite: require every value to be finite (host-side check; do not use inside jit).

    Returns:
      `x`, unchanged.

    Raises:
      TypeError: `x` is not an array or has the wrong dtype kind.
      ValueError: wrong ndim/shape, or non-finite values when `finite=True`.
    """
    if not hasattr(x, "shape") or not hasattr(x, "dtype"):
        raise TypeError(f"{name}: expected an array, got {type(x).__name__}")
    if ndim is not None and len(x.shape) != ndim:
        raise ValueError(f"{name}: expected {ndim} dimensions, got shape {tuple(x.shape)}")
    if shape is not None:
        if len(x.shape) != len(shape) or any(s is not None and s != d for s, d in zip(shape, x.shape)):
            raise ValueError(f"{name}: expected shape {_shape_str(shape)}, got {tuple(x.shape)}")
    if dtype_kind is not None and np.dtype(x.dtype).kind not in dtype_kind:
        raise TypeError(f"{name}: expected dtype kind in {dtype_kind!r}, got {np.dtype(x.dtype)}")
    if finite:
        try:
            ok = bool(np.all(np.isfinite(np.asarray(x))))
        except Exception:  # traced value: cannot check on the host
            ok = True
        if not ok:
            raise ValueError(f"{name}: expected finite values, found NaN or inf")
    return x


def check_positive(name: str, value, *, allow_zero: bool = False):
    """Check that a scalar (or every entry) is positive; return it."""
    arr = np.asarray(value)
    bad = np.any(arr < 0) if allow_zero else np.any(arr <= 0)
    if bad:
        what = "non-negative" if allow_zero else "positive"
        raise ValueError(f"{name}: expected {what} values, got {value!r}")
    return value
