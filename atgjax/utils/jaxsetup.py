"""JAX runtime settings atgjax uses: a persistent compilation cache (compiles are slow on small CPUs)."""

from __future__ import annotations

import os
from pathlib import Path


def enable_compilation_cache(path: str | os.PathLike | None = None) -> Path:
    """Turn on JAX's persistent compilation cache.

    Args:
      path: cache folder; default `$ATGJAX_JAX_CACHE` or `~/.cache/atgjax/jax`.

    Returns:
      The cache folder.
    """
    import jax

    folder = Path(path or os.environ.get("ATGJAX_JAX_CACHE") or Path.home() / ".cache" / "atgjax" / "jax")
    folder.mkdir(parents=True, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", str(folder))
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", -1)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
    return folder
