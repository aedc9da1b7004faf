"""Test configuration: strict numerics, a persistent JAX compile cache, headless MuJoCo rendering."""

import os
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

import jax  # noqa: E402
import pytest  # noqa: E402

from atgjax.utils.jaxsetup import enable_compilation_cache  # noqa: E402

REPO_ROOT = Path(__file__).resolve().parents[1]
enable_compilation_cache(os.environ.get("ATGJAX_JAX_CACHE", REPO_ROOT / ".jax_cache"))
jax.config.update("jax_numpy_rank_promotion", "raise")

DATA_DIR = Path(__file__).parent / "data"


@pytest.fixture(scope="session")
def data_dir() -> Path:
    return DATA_DIR
