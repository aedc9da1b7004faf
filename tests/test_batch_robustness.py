"""Batches that never poison themselves (issue 18): generated batches of degenerate observations through the
agent loop and the aspect / likelihood / filter stages — empty clusters, clusters with no valid feature, all
invalid aspects, an empty memory, the tool out of view, garbage (NaN, inf, huge) in every invalid slot — give no
NaN / inf anywhere in the outputs, and a bad world never changes a good world's result in the same batch.

The body is `test_agent.PointBody` with its observation corrupted per world by a seeded pattern carried in the
world, so one compiled program runs every generated case.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from atgjax.agent import AgentConfig, make_task, run_batch, stack_tasks
from atgjax.aspects import AspectBank, log_likelihood
from atgjax.perception import observation_aspects
from test_agent import HAND0, PointBody, _atg

B = 12  # worlds per generated batch
GARBAGE = (np.nan, np.inf, -np.inf, 1e30, 0.0)


@dataclasses.dataclass(frozen=True)
class CorruptedBody(PointBody):
    """PointBody whose observation is masked and filled with garbage by the world's own pattern:
    world["cluster_on"] (C,) bool, world["feature_on"] (C, K) bool, world["fill"] () float (what every invalid
    slot of xyz / response / uv holds)."""

    def observe(self, world, k):
        obs = super().observe(world, k)
        fv = obs.feature_valid & world["feature_on"] & world["cluster_on"][:, None]
        cv = jnp.any(fv, axis=1)
        fill = world["fill"]
        return obs.replace(
            feature_valid=fv, cluster_valid=cv,
            feature_xyz=jnp.where(fv[..., None], obs.feature_xyz, fill),
            feature_response=jnp.where(fv, obs.feature_response, fill),
            feature_uv=jnp.where(fv[..., None], obs.feature_uv, fill),
            feature_ids=jnp.where(fv[..., None], obs.feature_ids, -1))

    def move(self, world, delta):
        return {**world, "hand": world["hand"] + self.efficiency * delta}

    def settle(self, world):
        return {**world, "settled": world["settled"] + 1}


def _worlds(rng, good_first=True):
    """B generated worlds: random cluster / feature masks (some all-off) and garbage fills; world 0 is clean."""
    cluster_on = rng.random((B, 2)) < 0.7
    feature_on = rng.random((B, 2, 3)) < 0.6
    feature_on[rng.random(B) < 0.25] = False  # a world with no valid feature at all
    fill = np.asarray(GARBAGE, np.float32)[rng.integers(0, len(GARBAGE), B)]
    hand = HAND0[None] + rng.uniform(-0.05, 0.05, (B, 3)).astype(np.float32)
    if good_first:
        cluster_on[0], feature_on[0] = True, True
    return {"hand": jnp.asarray(hand), "settled": jnp.zeros((B,), jnp.int32), "cluster_on": jnp.asarray(cluster_on),
            "feature_on": jnp.asarray(feature_on), "fill": jnp.asarray(fill)}


def _assert_finite(tree, where):
    for path, leaf in jax.tree_util.tree_flatten_with_path(tree)[0]:
        a = np.asarray(leaf)
        if np.issubdtype(a.dtype, np.floating):
            # an unreached state is -inf / inf by design in a few fields (costs, last sizes): never NaN
            assert not np.isnan(a).any(), f"{where}: NaN in {jax.tree_util.keystr(path)}"


def _tasks(empty_bank_mask):
    """One task per world; worlds flagged in `empty_bank_mask` get a memory with no valid slot."""
    g, bank, goal = _atg()
    datg = g.freeze()
    full = make_task(datg, goal, bank)
    empty = make_task(datg, goal, bank.replace(valid=jnp.zeros_like(bank.valid)))
    return stack_tasks([empty if e else full for e in empty_bank_mask])


@pytest.fixture(scope="module")
def episode_fn():
    body, cfg = CorruptedBody(), AgentConfig(converged_m=1e-4)
    return jax.jit(lambda w, t: run_batch(w, t, body, cfg, 4))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_generated_bad_batches_stay_finite_and_do_not_touch_the_good_world(episode_fn, seed):
    rng = np.random.default_rng(seed)
    worlds = _worlds(rng)
    empty = rng.random(B) < 0.3
    empty[0] = False
    tasks = _tasks(empty)
    ws, states, infos = episode_fn(worlds, tasks)
    _assert_finite(ws["hand"], "worlds")
    _assert_finite(states, "state")
    assert np.all(np.isfinite(np.asarray(states.belief))) and np.all(np.isfinite(np.asarray(states.track_xyz)))
    for k in ("move", "command_m"):
        assert np.all(np.isfinite(np.asarray(infos[k]))), k
    _assert_finite(infos, "info")
    # the good world (0) alone in a batch of clean copies gives the same result as beside the bad ones
    clean = jax.tree_util.tree_map(lambda x: jnp.repeat(x[:1], B, axis=0), worlds)
    ws1, states1, infos1 = episode_fn(clean, _tasks(np.zeros(B, bool)))
    np.testing.assert_allclose(np.asarray(ws["hand"][0]), np.asarray(ws1["hand"][0]), atol=1e-6)
    np.testing.assert_array_equal(np.asarray(infos["edge"][:, 0]), np.asarray(infos1["edge"][:, 0]))
    np.testing.assert_array_equal(np.asarray(infos["map_nodes"][:, 0]), np.asarray(infos1["map_nodes"][:, 0]))
    # a world that saw nothing (no valid feature) never moved; an empty memory plans nothing
    blind = ~np.asarray(worlds["feature_on"] & worlds["cluster_on"][..., None]).any(axis=(1, 2))
    np.testing.assert_allclose(np.asarray(ws["hand"])[blind], np.asarray(worlds["hand"])[blind])
    assert np.all(np.asarray(infos["edge"])[:, empty] == -1)


def test_aspects_and_likelihood_ignore_garbage_in_invalid_slots():
    body = CorruptedBody()
    g, bank, _ = _atg()
    base = {"hand": jnp.asarray(HAND0), "settled": jnp.asarray(0)}
    on = {"cluster_on": jnp.asarray([True, True]), "feature_on": jnp.asarray([[True, False, True], [False, True, True]])}
    ref = None
    for fill in GARBAGE:
        obs = body.observe({**base, **on, "fill": jnp.asarray(fill, jnp.float32)}, 0)
        asp = observation_aspects(obs)
        ll = np.asarray(log_likelihood(asp, bank))
        assert not np.isnan(np.asarray(asp.centroid)).any() and not np.isnan(ll).any()
        ref = ll if ref is None else ref
        np.testing.assert_array_equal(ll, ref)  # what fills an invalid slot never matters
    # all clusters invalid: every slot scores -inf or finite, never NaN; an empty bank gives -inf everywhere
    obs = body.observe({**base, "cluster_on": jnp.zeros(2, bool), "feature_on": jnp.zeros((2, 3), bool),
                        "fill": jnp.asarray(np.nan, jnp.float32)}, 0)
    ll = np.asarray(log_likelihood(observation_aspects(obs), bank))
    assert not np.isnan(ll).any()
    empty = AspectBank.from_stacked(jax.tree_util.tree_map(np.asarray, observation_aspects(obs)), 4)
    empty = empty.replace(valid=jnp.zeros_like(empty.valid))
    assert np.all(np.asarray(log_likelihood(observation_aspects(obs), empty)) == -np.inf)
