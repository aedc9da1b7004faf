"""Sharded sweeps: results on 4 virtual CPU devices equal the single-device results exactly; padding never leaks.

XLA's device count is fixed when JAX initializes, so the multi-device half runs in a subprocess with
XLA_FLAGS=--xla_force_host_platform_device_count=4 set before JAX starts.
"""

import json
import os
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from atgjax.studies.sharding import masked_mean, pad_trials, padded_size, sharded_map, trial_mesh


def _trial(x, static):
    # A small nonlinear per-trial computation with a loop, like a servo iteration.
    def body(carry, _):
        return jnp.tanh(carry * static["gain"] + x["b"]), None

    out, _ = jax.lax.scan(body, x["a"], None, length=5)
    return {"y": out, "s": jnp.sum(out)}


def _inputs(n):
    rng = np.random.default_rng(0)
    return {"a": rng.normal(size=(n, 3)).astype(np.float32), "b": rng.normal(size=(n,)).astype(np.float32)[:, None]
            * np.ones((1, 3), np.float32)}


def test_padded_size_and_padding():
    assert padded_size(125, 4) == 128 and padded_size(8, 4) == 8 and padded_size(1, 8) == 8
    tree, valid = pad_trials({"x": np.arange(5)}, 8)
    assert tree["x"].tolist() == [0, 1, 2, 3, 4, 4, 4, 4]
    assert valid.tolist() == [True] * 5 + [False] * 3
    with pytest.raises(ValueError, match="leading trial axis"):
        pad_trials({"x": np.zeros(3), "y": np.zeros(4)}, 8)
    with pytest.raises(ValueError, match="n:"):
        padded_size(0, 4)


def test_sharded_map_equals_plain_vmap_single_device():
    inputs = _inputs(7)
    static = {"gain": jnp.float32(0.7)}
    out = sharded_map(_trial, inputs, static, mesh=trial_mesh(jax.devices()[:1]), chunk_size=3)
    ref = jax.jit(jax.vmap(_trial, in_axes=(0, None)))(inputs, static)
    assert out["y"].shape == (7, 3)
    # Same math, separately compiled: equal to float32 rounding (bitwise on the CPU; a GPU may fuse differently).
    np.testing.assert_allclose(out["y"], np.asarray(ref["y"]), rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(out["s"], np.asarray(ref["s"]), rtol=1e-6, atol=1e-6)


def test_masked_mean_ignores_padding():
    values = jnp.array([1.0, 2.0, 3.0, 100.0])
    valid = jnp.array([True, True, True, False])
    assert float(masked_mean(values, valid)) == 2.0


SCRIPT = textwrap.dedent(
    """
    import json, sys
    import jax, jax.numpy as jnp, numpy as np
    sys.path.insert(0, {tests!r})
    from test_sharding import _trial, _inputs
    from atgjax.studies.sharding import sharded_map, trial_mesh
    assert len(jax.devices()) == 4, jax.devices()
    inputs = _inputs(7)
    static = {{"gain": jnp.float32(0.7)}}
    multi = sharded_map(_trial, inputs, static, mesh=trial_mesh())
    single = sharded_map(_trial, inputs, static, mesh=trial_mesh(jax.devices()[:1]))
    print(json.dumps({{"multi": np.asarray(multi["y"]).tolist(), "single": np.asarray(single["y"]).tolist(),
                      "n_multi": len(multi["s"]), "n_dev": len(jax.devices())}}))
    """
)


def test_four_virtual_devices_equal_single_device():
    env = dict(os.environ)
    env["XLA_FLAGS"] = (env.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=4").strip()
    env["JAX_PLATFORMS"] = "cpu"
    code = SCRIPT.format(tests=os.path.dirname(__file__))
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    assert result["n_dev"] == 4
    assert result["n_multi"] == 7  # 7 trials padded to 8 on 4 devices; the padded one is dropped
    assert result["multi"] == result["single"]
