"""JAX runtime settings atgjax uses: a persistent compilation cache and, on CPU-only installs, XLA's classic
(non-MLIR) fusion emitters (compiles are slow on small CPUs and dominate the studies' run time there).

XLA's CPU backend compiles the studies' programs (MJX physics, the CNN trace) 1.3-2.4x faster with
`--xla_cpu_use_fusion_emitters=false` (no run-time cost measured on the 2-core machine, docs/benchmarks.md). The
operations are the same but their float rounding is not: on the socket scene, 100 MJX steps and the CNN features of
two worlds differed by at most 1.7e-6 (qpos), 2.4e-7 m (feature points) and 8.6e-6 (responses), with the same
feature ids (2026-12-18). Each setting is deterministic; the flags are part of the results' code identity
(`atgjax.utils.provenance.code_identity`), so a resumed run never mixes the two. `use_fast_cpu_compile()` adds the flag to $XLA_FLAGS before JAX creates its CPU
client, only where no GPU/TPU plugin is installed and only after a subprocess showed that this jaxlib accepts it
(XLA aborts on a flag it does not know; the check is stamped per jaxlib version in the compile cache folder).
Opt out with ATGJAX_FAST_COMPILE=0.
"""

from __future__ import annotations

import hashlib
import importlib.metadata
import os
import subprocess
import sys
from pathlib import Path

FAST_COMPILE_FLAGS = ("--xla_cpu_use_fusion_emitters=false",)


def default_cache_dir() -> Path:
    return Path(os.environ.get("ATGJAX_JAX_CACHE") or Path.home() / ".cache" / "atgjax" / "jax")


def _gpu_plugin_installed() -> bool:
    names = {(d.metadata["Name"] or "").lower().replace("_", "-") for d in importlib.metadata.distributions()}
    return any(n.startswith(("jax-cuda", "jax-rocm", "jaxlib-cuda")) or n == "libtpu" for n in names)


def _flags_accepted(flags, stamp_dir: Path) -> bool:
    """XLA accepts `flags` (checked in a subprocess, since an unknown flag is fatal); stamped per jaxlib version."""
    try:
        version = importlib.metadata.version("jaxlib")
    except importlib.metadata.PackageNotFoundError:
        return False
    digest = hashlib.sha256(" ".join(flags).encode()).hexdigest()[:12]
    stamp = Path(stamp_dir) / f"xla_flags_ok-{version}-{digest}"
    if stamp.exists():
        return True
    env = dict(os.environ, XLA_FLAGS=" ".join(flags), JAX_PLATFORMS="cpu")
    probe = "import jax, jax.numpy as jnp; jax.block_until_ready(jax.jit(lambda x: x + 1)(jnp.zeros(2)))"
    try:
        ok = subprocess.run([sys.executable, "-c", probe], env=env, capture_output=True, timeout=300).returncode == 0
    except (OSError, subprocess.SubprocessError):
        return False
    if ok:
        from atgjax.utils.io import atomic_write_text

        try:
            stamp.parent.mkdir(parents=True, exist_ok=True)
            atomic_write_text(stamp, version + "\n")
        except OSError:
            pass
    return ok


def use_fast_cpu_compile(stamp_dir: str | os.PathLike | None = None) -> bool:
    """Add `FAST_COMPILE_FLAGS` to $XLA_FLAGS (see the module docstring). Call it before JAX's first computation;
    later it has no effect. Returns whether the flags are set."""
    if os.environ.get("ATGJAX_FAST_COMPILE", "1") == "0" or _gpu_plugin_installed():
        return False
    current = os.environ.get("XLA_FLAGS", "")
    missing = [f for f in FAST_COMPILE_FLAGS if f.split("=")[0] not in current]
    if not missing:
        return True
    if not _flags_accepted(missing, Path(stamp_dir) if stamp_dir else default_cache_dir()):
        return False
    os.environ["XLA_FLAGS"] = " ".join([current, *missing]).strip()
    return True


def enable_compilation_cache(path: str | os.PathLike | None = None) -> Path:
    """Turn on JAX's persistent compilation cache.

    Args:
      path: cache folder; default `$ATGJAX_JAX_CACHE` or `~/.cache/atgjax/jax`.

    Returns:
      The cache folder.
    """
    import jax

    folder = Path(path) if path else default_cache_dir()
    folder.mkdir(parents=True, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", str(folder))
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", -1)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
    return folder
