"""Test configuration: strict numerics, a persistent JAX compile cache, fast XLA compiles, headless MuJoCo.

The suite is compile-bound (tiny shapes, many distinct programs), so on the CPU it asks XLA for the classic
(non-MLIR) fusion emitters (`atgjax.utils.jaxsetup.use_fast_cpu_compile`, as the CLI does), which compile these
programs 1.3-2.4x faster with the same operations (float rounding differs by ~1e-6 relative) and no run-time cost
measured here (LLVM -O0 compiles faster still but doubles the run time of the heavier programs: a
wash over the suite, so not used). The flag is checked once per jaxlib version in a subprocess (XLA aborts on a
flag it does not know) and only used where no GPU plugin is installed. Opt out with ATGJAX_TEST_FAST_COMPILE=0.
Every compile is kept in the persistent cache (not only those over 0.5 s), so notebook kernels, which are other
processes, reuse the suite's programs; ATGJAX_TEST_CACHE_MIN_S sets that threshold.
"""

import os
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

REPO_ROOT = Path(__file__).resolve().parents[1]
CACHE_DIR = Path(os.environ.get("ATGJAX_JAX_CACHE", REPO_ROOT / ".jax_cache"))

from atgjax.utils.jaxsetup import enable_compilation_cache, use_fast_cpu_compile  # noqa: E402

if os.environ.get("ATGJAX_TEST_FAST_COMPILE", "1") != "0":
    use_fast_cpu_compile(CACHE_DIR)  # before jax creates its CPU client (and inherited by subprocesses)

import jax  # noqa: E402
import pytest  # noqa: E402

enable_compilation_cache(CACHE_DIR)
# Keep small compiles too: notebook kernels run in other processes and then find them in the cache.
jax.config.update("jax_persistent_cache_min_compile_time_secs", float(os.environ.get("ATGJAX_TEST_CACHE_MIN_S", 0)))
jax.config.update("jax_numpy_rank_promotion", "raise")

DATA_DIR = Path(__file__).parent / "data"

# Test files in decreasing cold-cache run time (2-core CPU, docs/benchmarks.md "Test suite time"), run first. Under
# pytest-xdist (`make test`: 2 workers, `--dist loadfile`) each file runs whole on one worker, so a long file
# collected late would run alone at the end; the rest keep pytest's order. Tests do not depend on the order.
LONGEST_FIRST = (
    "test_socket_placement.py", "test_drill_servo.py", "test_search.py", "test_sim_rollout_record.py", "test_rollout.py",
    "test_train.py", "test_batch_robustness.py",
    "test_refine.py", "test_hierarchical.py", "test_likelihood_aspect_order.py", "test_repeatability.py",
    "test_guided_windows.py", "test_pose_estimation.py", "test_controllers.py", "test_plan_tables.py",
    "test_learn_demonstrators.py", "test_agent.py",
)


def pytest_collection_modifyitems(config, items):
    rank = {name: i for i, name in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable: each file's own order is kept


@pytest.fixture(scope="session")
def data_dir() -> Path:
    return DATA_DIR
