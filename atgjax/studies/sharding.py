"""Sharding a sweep's trial axis over every visible device (and host) with `jax.sharding`.

The per-trial function is written for one trial; `sharded_map` vmaps it, pads the trial axis to a multiple
of the device count (padding is masked out and never returned), places the batch with a
`NamedSharding(mesh, P("trials"))`, runs one jitted computation per chunk, and gathers the results on the
host. The same code runs on 1 device, on N GPUs of one host, and on several hosts.

Several hosts (one process per host, or per GPU): call `init_distributed()` first in every process. With no
`ATGJAX_*` variables it lets `jax.distributed.initialize()` detect the cluster (it reads the variables SLURM
and Open MPI set); otherwise it reads

    ATGJAX_COORDINATOR   host:port of process 0 (e.g. "node0:1234")
    ATGJAX_NUM_PROCESSES total number of processes
    ATGJAX_PROCESS_ID    this process's rank (0-based)

Every process builds the same global trial list; each feeds the rows its own devices hold
(`jax.make_array_from_process_local_data`), and results are all-gathered, so every process returns the full
result (only process 0 should write files: `is_main_process`).
"""

from __future__ import annotations

import os
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec as P

TRIAL_AXIS = "trials"


def init_distributed() -> bool:
    """Initialize JAX's multi-process runtime if this is a multi-process job.

    Returns:
      True if `jax.distributed.initialize` was called.
    """
    coord = os.environ.get("ATGJAX_COORDINATOR")
    if coord:
        n = int(os.environ["ATGJAX_NUM_PROCESSES"])
        rank = int(os.environ["ATGJAX_PROCESS_ID"])
        jax.distributed.initialize(coordinator_address=coord, num_processes=n, process_id=rank)
        return True
    world = int(os.environ.get("SLURM_NTASKS", os.environ.get("OMPI_COMM_WORLD_SIZE", "1")))
    if world > 1:
        jax.distributed.initialize()
        return True
    return False


def is_main_process() -> bool:
    """True on process 0 (the one that writes files)."""
    return jax.process_index() == 0


def trial_mesh(devices=None) -> Mesh:
    """A 1-D mesh over `devices` (default: every device of every process) with axis name "trials"."""
    devices = jax.devices() if devices is None else list(devices)
    if not devices:
        raise ValueError("devices: expected at least one device")
    return Mesh(np.asarray(devices), (TRIAL_AXIS,))


def padded_size(n: int, multiple: int) -> int:
    """The smallest multiple of `multiple` that is >= n."""
    if n <= 0:
        raise ValueError(f"n: expected a positive number of trials, got {n}")
    if multiple <= 0:
        raise ValueError(f"multiple: expected a positive integer, got {multiple}")
    return -(-n // multiple) * multiple


def pad_trials(tree: Any, n_total: int) -> tuple[Any, np.ndarray]:
    """Pad every leaf's leading (trial) axis to `n_total` by repeating the last trial.

    Repeating a real trial (rather than zeros) keeps padded lanes numerically benign; the returned
    `valid` mask (n_total,) marks the real trials, and callers drop the rest.

    Raises:
      ValueError: leaves disagree on the trial count, or `n_total` is too small.
    """
    leaves = jax.tree_util.tree_leaves(tree)
    if not leaves:
        raise ValueError("inputs: expected at least one array leaf")
    n = int(np.shape(leaves[0])[0])
    for leaf in leaves:
        if np.shape(leaf)[:1] != (n,):
            raise ValueError(f"inputs: every leaf needs the same leading trial axis {n}, got shape {np.shape(leaf)}")
    if n_total < n:
        raise ValueError(f"n_total: {n_total} is smaller than the number of trials {n}")

    def pad(x):
        x = np.asarray(x)
        if n_total == n:
            return x
        return np.concatenate([x, np.repeat(x[-1:], n_total - n, axis=0)], axis=0)

    return jax.tree_util.tree_map(pad, tree), np.arange(n_total) < n


def _put_global(x: np.ndarray, sharding: NamedSharding):
    if jax.process_count() == 1:
        return jax.device_put(x, sharding)
    n_local = x.shape[0] // jax.process_count()
    start = jax.process_index() * n_local
    return jax.make_array_from_process_local_data(sharding, x[start : start + n_local], x.shape)


def _gather(x) -> np.ndarray:
    if jax.process_count() == 1:
        return np.asarray(x)
    from jax.experimental import multihost_utils

    return np.asarray(multihost_utils.process_allgather(x, tiled=True))


def sharded_map(
    fn: Callable[[Any, Any], Any],
    inputs: Any,
    static: Any = None,
    *,
    mesh: Mesh | None = None,
    chunk_size: int | None = None,
    on_chunk: Callable[[int, int], None] | None = None,
    batched: bool = False,
) -> Any:
    """Run `fn` over the leading trial axis of `inputs`, sharded over `mesh`, and gather on the host.

    Args:
      fn: per-trial function `fn(trial_inputs, static) -> pytree of arrays` (one trial; vmapped here).
      inputs: pytree of arrays with a common leading trial axis (N, ...).
      static: a pytree shared by every trial (replicated on every device), e.g. the learned ATG.
      mesh: a 1-D mesh with axis "trials" (default: `trial_mesh()`).
      chunk_size: trials per jitted call (rounded up to a multiple of the device count); default all at once.
        Every chunk has the same shape, so they share one compiled executable.
      on_chunk: optional callback `on_chunk(done, total)` after each chunk (progress display).
      batched: `fn` takes the whole chunk (leading trial axis) instead of one trial, e.g. to run optional stages
        once per chunk on a batched predicate (`atgjax.agent.run_batch`); it must treat trials independently.

    Returns:
      The outputs as NumPy arrays with leading axis N (padding removed).
    """
    mesh = trial_mesh() if mesh is None else mesh
    n_dev = int(mesh.devices.size)
    leaves = jax.tree_util.tree_leaves(inputs)
    if not leaves:
        raise ValueError("inputs: expected at least one array leaf")
    n = int(np.shape(leaves[0])[0])
    chunk = padded_size(min(n, chunk_size or n), n_dev)
    n_total = padded_size(n, chunk)
    padded, _ = pad_trials(inputs, n_total)

    batch_sharding = NamedSharding(mesh, P(TRIAL_AXIS))
    replicated = NamedSharding(mesh, P())
    static_dev = None if static is None else jax.device_put(static, replicated)

    run_chunk = _compiled_chunk_runner(fn, batch_sharding, batched)
    outputs = []
    for start in range(0, n_total, chunk):
        host_chunk = jax.tree_util.tree_map(lambda x: x[start : start + chunk], padded)
        dev_chunk = jax.tree_util.tree_map(lambda x: _put_global(x, batch_sharding), host_chunk)
        outputs.append(jax.tree_util.tree_map(_gather, run_chunk(dev_chunk, static_dev)))
        if on_chunk is not None:
            on_chunk(min(start + chunk, n), n)
    return jax.tree_util.tree_map(lambda *xs: np.concatenate(xs, axis=0)[:n], *outputs)


_RUNNERS: dict = {}


def _compiled_chunk_runner(fn, batch_sharding, batched: bool = False):
    """One jitted, vmapped runner per (fn, sharding), so repeated sweeps reuse the compiled executable."""
    key = (fn, batch_sharding, batched)
    if key not in _RUNNERS:

        def run(batch, static_arg):
            out = fn(batch, static_arg) if batched else jax.vmap(fn, in_axes=(0, None))(batch, static_arg)
            return jax.lax.with_sharding_constraint(out, batch_sharding)

        _RUNNERS[key] = jax.jit(run)
    return _RUNNERS[key]


def masked_mean(values: jnp.ndarray, valid: jnp.ndarray) -> jnp.ndarray:
    """Mean of `values` over entries with `valid` (padding never enters a summary)."""
    valid = valid.astype(values.dtype)
    return jnp.sum(values * valid) / jnp.maximum(jnp.sum(valid), 1.0)
