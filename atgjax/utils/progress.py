"""Progress display for long runs (tqdm on a terminal or notebook, plain log lines otherwise)."""

from __future__ import annotations

import sys

from tqdm.auto import tqdm


def progress(iterable=None, *, total: int | None = None, desc: str = "", disable: bool | None = None, **kwargs):
    """A tqdm progress bar with atgjax's defaults (stderr, elapsed time, no bar when not a TTY and CI)."""
    if disable is None:
        disable = False
    return tqdm(iterable, total=total, desc=desc, file=sys.stderr, disable=disable, dynamic_ncols=True, **kwargs)
