"""The agent loop (`atgjax.agent`) on a hand-built ATG and a point-mass body (no MuJoCo), against values worked
out by hand: tool node 0 and target node 1 linked by an a_VV to interaction node 2, an a_RP 2 → 3 (goal)."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from atgjax.actions import REF_BODY, RobotProprio, VisualVisual
from atgjax.agent import AgentConfig, assign_nodes, fallback_nodes, init_state, make_task, node_loglik, run_episode
from atgjax.agent.step import agent_step
from atgjax.aspects import AspectBank
from atgjax.graph import ATG
from atgjax.perception import Observation, observation_aspects
from atgjax.sim.sensors import FRAME_INDEX, ROBOT_FRAMES

TOOL_LOCAL = np.array([[0.0, 0.0, -0.05], [0.02, 0.0, -0.05], [0.0, 0.02, -0.04]], np.float32)  # hand frame
TARGET = np.array([[0.4, 0.1, 0.02], [0.42, 0.1, 0.02], [0.4, 0.12, 0.03]], np.float32)  # world, fixed
HAND0 = np.array([0.3, 0.0, 0.2], np.float32)
HAND_GOAL = np.array([0.41, 0.11, 0.1], np.float32)  # where the demonstration put the hand
SEAT = np.array([0.0, 0.0, -0.03], np.float32)
TOOL_IDS = np.array([[1, -1, -1], [2, -1, -1], [3, -1, -1]], np.int32)
TARGET_IDS = np.array([[4, -1, -1], [5, -1, -1], [6, -1, -1]], np.int32)


@dataclasses.dataclass(frozen=True)
class _PCfg:
    max_clusters: int = 2


@dataclasses.dataclass(frozen=True)
class PointBody:
    """A hand that moves by `efficiency` times what it is commanded (1: exactly), holding a tool with three
    features; a fixed target."""

    pcfg: _PCfg = _PCfg()
    target_visible: bool = True
    has_search: bool = False
    efficiency: float = 1.0

    def observe(self, world, k):
        tool = world["hand"][None, :] + TOOL_LOCAL
        ids = jnp.stack([jnp.asarray(TOOL_IDS), jnp.asarray(TARGET_IDS)])
        xyz = jnp.stack([tool, jnp.asarray(TARGET)])
        valid = jnp.stack([jnp.ones(3, bool), jnp.full((3,), self.target_visible)])
        r = len(ROBOT_FRAMES)
        frame_pos = jnp.zeros((r, 3)).at[FRAME_INDEX["right_palm"]].set(world["hand"])
        return Observation(feature_ids=ids, feature_level=jnp.full((2, 3), 5, jnp.int32),
                           feature_response=jnp.ones((2, 3)), feature_xyz=xyz, feature_uv=jnp.zeros((2, 3, 2)),
                           feature_valid=valid, cluster_valid=jnp.any(valid, axis=1), frame_pos=frame_pos,
                           frame_rot=jnp.tile(jnp.eye(3), (r, 1, 1)), holding=jnp.zeros((r,), bool),
                           force=jnp.zeros(3), force_valid=jnp.asarray(False), cam_pos=jnp.zeros(3),
                           cam_rot=jnp.eye(3))

    def move(self, world, delta):
        return {"hand": world["hand"] + self.efficiency * delta, "settled": world["settled"]}

    def settle(self, world):
        return {"hand": world["hand"], "settled": world["settled"] + 1}

    def wrist(self, world):
        return jnp.zeros((6,), jnp.float32)


def _world(hand=HAND0):
    return {"hand": jnp.asarray(hand, jnp.float32), "settled": jnp.asarray(0, jnp.int32)}


def _atg():
    obs = PointBody().observe(_world(), 0)
    asp = jax.tree_util.tree_map(np.asarray, observation_aspects(obs))
    g = ATG("toy")
    tool = g.add_node(jax.tree_util.tree_map(lambda x: x[0], asp), cluster_id=0, name="tool")
    target = g.add_node(jax.tree_util.tree_map(lambda x: x[1], asp), cluster_id=1, name="target")
    inter = g.add_node(None, name="interaction")
    goal = g.add_node(None, name="seated")
    offset = HAND_GOAL[None, :] + TOOL_LOCAL - TARGET  # tool feature m's goal = target feature m + offset_m
    vv = VisualVisual.create(TOOL_IDS, TARGET_IDS[:, None, :], offset, frame_id=FRAME_INDEX["right_palm"])
    g.add_visual_visual(tool, target, inter, vv)
    g.add_edge(inter, goal, RobotProprio.create([FRAME_INDEX["right_palm"]], SEAT[None], reference=REF_BODY))
    bank = AspectBank.from_stacked(asp, 4, node_ids=np.array([tool, target], np.int32))
    return g, bank, goal


def _task(**kw):
    g, bank, goal = _atg()
    return make_task(g.freeze(), goal, bank, **kw), g


def test_step_by_step_against_hand_computed_values():
    task, _ = _task()
    body, cfg = PointBody(), AgentConfig(converged_m=1e-4)
    step = jax.jit(lambda w, s: agent_step(w, s, task, body, cfg))
    w, s = _world(), init_state(task, 2)
    w, s, info = step(w, s)  # tool -> node 0, target -> node 1; the a_VV (edge 0 or its pair 1) moves the hand
    assert np.asarray(info["map_nodes"]).tolist() == [0, 1]
    assert int(info["edge"]) in (0, 1) and int(info["kind"]) == 2
    np.testing.assert_allclose(np.asarray(info["move"]), HAND_GOAL - HAND0, atol=1e-6)
    np.testing.assert_allclose(np.asarray(w["hand"]), HAND_GOAL, atol=1e-6)
    w, s, info = step(w, s)  # re-observed: converged -> predicted interaction; the a_RP seats in the same step
    assert bool(info["vv_completed"]) and int(info["edge"]) == 2
    np.testing.assert_allclose(np.asarray(info["move"]), SEAT, atol=1e-6)
    assert int(w["settled"]) == 1 and bool(s.has_action)
    w, s, info = step(w, s)  # predicted with the a_RP: at the goal, nothing executed
    assert bool(info["at_goal"]) and int(info["edge"]) == -1 and bool(s.done)
    np.testing.assert_allclose(np.asarray(w["hand"]), HAND_GOAL + SEAT, atol=1e-6)


def test_vv_not_executed_when_its_target_is_unobserved():
    task, _ = _task()
    body = PointBody(target_visible=False)
    w, s, info = jax.jit(lambda w: run_episode(w, task, body, AgentConfig(), 3))(_world())
    assert np.all(np.asarray(info["edge"]) == -1)
    np.testing.assert_allclose(np.asarray(w["hand"]), HAND0)


def test_merge_fallback_plans_from_the_most_similar_node_with_a_path():
    g, bank, goal = _atg()
    orphan = g.add_node(g.nodes[0].aspect, name="tool seen in another ATG")  # no edges: no path to the goal
    fb = fallback_nodes(g, goal)
    assert fb[orphan] == 0 and fb[0] == 0 and fb[goal] == goal
    # memory knows the tool only as the orphan node: planning needs the fallback to reach the goal
    bank2 = AspectBank.from_stacked(jax.tree_util.tree_map(lambda *x: np.stack(x), *[
        jax.tree_util.tree_map(lambda a: np.asarray(a)[i], observation_aspects(PointBody().observe(_world(), 0)))
        for i in (0, 1)]), 4, node_ids=np.array([orphan, 1], np.int32))
    body, cfg = PointBody(), AgentConfig()
    no_fb = make_task(g.freeze(), goal, bank2)
    with_fb = make_task(g.freeze(), goal, bank2, fallback=fb)
    _, _, i0 = agent_step(_world(), init_state(no_fb, 2), no_fb, body, cfg)
    _, _, i1 = agent_step(_world(), init_state(with_fb, 2), with_fb, body, cfg)
    assert int(i0["edge"]) == -1 and not bool(i0["merged"])
    assert bool(i1["merged"]) and int(i1["edge"]) in (0, 1)


def test_batched_episode_equals_single_runs_and_does_not_recompile():
    task, _ = _task()
    body, cfg = PointBody(), AgentConfig(converged_m=1e-4)
    fn = jax.jit(lambda w: run_episode(w, task, body, cfg, 4))
    hands = HAND0[None] + np.random.default_rng(0).uniform(-0.05, 0.05, (5, 3)).astype(np.float32)
    batch = jax.vmap(lambda h: fn(_world(h)))(jnp.asarray(hands))
    for i, h in enumerate(hands):
        one = fn(_world(h))
        for a, b in zip(jax.tree_util.tree_leaves(one), jax.tree_util.tree_leaves(batch)):
            a, b = np.asarray(a), np.asarray(b)[i]
            if np.issubdtype(a.dtype, np.floating):  # vmapped reductions may round differently
                np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-5)
            else:  # decisions (MAP nodes, edges, flags) exactly
                np.testing.assert_array_equal(a, b)
    np.testing.assert_allclose(np.asarray(batch[0]["hand"]), np.broadcast_to(HAND_GOAL + SEAT, (5, 3)), atol=1e-5)
    before = fn._cache_size()
    for h in hands:
        fn(_world(h))
    assert fn._cache_size() == before


def _vv_runs(efficiency, max_repeats):
    """One episode on a hand that moves `efficiency` x its command: (a_VV executions, hand at the seating step)."""
    task, _ = _task()
    cfg = AgentConfig(max_repeats=max_repeats, converged_m=0.001)
    body = PointBody(efficiency=efficiency)
    probe = lambda w: w["hand"]  # noqa: E731
    _, _, info = jax.jit(lambda w: run_episode(w, task, body, cfg, max_repeats + 2, probe=probe))(_world())
    kind = np.asarray(info["kind"])
    seat = int(np.argmax(kind == 1))  # KIND_RP: the step that completes the a_VV and seats
    assert np.any(kind == 1)
    return int(np.sum(kind == 2)), np.asarray(info["probe"])[seat]


def test_closed_loop_vv_converges_where_one_execution_does_not():
    """000 §III-A5: the a_VV runs again on fresh observations until convergence. A 60 % actuator leaves 0.4^k of
    the 185.2 mm start error after k executions; the loop stops once the command (0.4^k x 185.2 mm) is under 1 mm:
    0.4^5 x 185.2 = 1.90 mm is still executed, 0.4^6 x 185.2 = 0.76 mm is not, so 6 executions, 0.76 mm left."""
    start = float(np.linalg.norm(HAND_GOAL - HAND0))
    n1, hand1 = _vv_runs(0.6, 1)
    assert n1 == 1
    assert float(np.linalg.norm(hand1 - HAND_GOAL)) == pytest.approx(0.4 * start, rel=1e-4)
    n8, hand8 = _vv_runs(0.6, 8)
    assert n8 == 6
    assert float(np.linalg.norm(hand8 - HAND_GOAL)) == pytest.approx(0.4 ** 6 * start, rel=1e-3)


def test_closed_loop_vv_stops_when_the_command_grows():
    """An actuator that overshoots 2.5x turns the error e into -1.5 e: the second command is 1.5x the first, so the
    loop executes once and stops (a diverging servo) with 1.5 x 185.2 mm left instead of running away."""
    start = float(np.linalg.norm(HAND_GOAL - HAND0))
    n, hand = _vv_runs(2.5, 6)
    assert n == 1
    assert float(np.linalg.norm(hand - HAND_GOAL)) == pytest.approx(1.5 * start, rel=1e-4)


def test_node_loglik_takes_the_best_slot_per_node_and_assign_nodes_is_distinct():
    ll = jnp.asarray([[-1.0, -5.0, -2.0, -jnp.inf], [-3.0, -0.5, -9.0, -1.0]])
    out = np.asarray(node_loglik(ll, jnp.asarray([0, 1, 0, -1]), jnp.asarray([True, True, True, False]), 3))
    np.testing.assert_allclose(out, [[-1.0, -5.0, -np.inf], [-3.0, -0.5, -np.inf]])
    # both clusters prefer node 0; the joint MAP of distinct nodes gives it to cluster 1 (the better sum)
    belief = jnp.asarray([[0.5, 0.45, 0.05], [0.9, 0.01, 0.09]])
    assert np.asarray(assign_nodes(belief, jnp.asarray([True, True]), False)).tolist() == [0, 0]
    assert np.asarray(assign_nodes(belief, jnp.asarray([True, True]), True)).tolist() == [1, 0]
    # one node with belief left: the more probable cluster takes it, the other none
    belief = jnp.asarray([[0.0, 0.0, 1.0], [0.0, 0.0, 1.0]])
    assert np.asarray(assign_nodes(belief, jnp.asarray([True, True]), True)).tolist() == [2, -1]
    b3 = jnp.asarray([[0.6, 0.3, 0.1], [0.7, 0.2, 0.1], [0.1, 0.1, 0.8]])
    assert np.asarray(assign_nodes(b3, jnp.asarray([True, True, True]), True)).tolist() == [1, 0, 2]


def test_make_task_rejects_bad_arguments():
    g, bank, goal = _atg()
    with pytest.raises(ValueError, match="goal"):
        make_task(g.freeze(), 99, bank)
    with pytest.raises(ValueError, match="search_edges"):
        make_task(g.freeze(), goal, bank, search_edges=[7])
    with pytest.raises(TypeError, match="datg"):
        make_task(g, goal, bank)


def test_match_clusters_follows_the_moved_tool_when_segmentation_reorders_clusters():
    from atgjax.agent.step import match_clusters

    track = jnp.asarray([[0.40, 0.10, 0.02], [0.35, 0.05, 0.15]])  # bolt, tool (already moved by the command)
    new = jnp.asarray([[0.36, 0.05, 0.14], [0.40, 0.10, 0.02]])  # the tool is now the larger cluster: slot 0
    v = jnp.asarray([True, True])
    assert np.asarray(match_clusters(new, v, track, v)).tolist() == [1, 0]
    assert np.asarray(match_clusters(track, v, track, v)).tolist() == [0, 1]
    assert np.asarray(match_clusters(new, v, track, jnp.asarray([False, False]))).tolist() == [0, 1]
    t3 = jnp.concatenate([track, jnp.asarray([[0.0, 0.0, 0.5]])])
    n3 = jnp.concatenate([jnp.asarray([[0.0, 0.01, 0.5]]), new])
    assert np.asarray(match_clusters(n3, jnp.ones(3, bool), t3, jnp.ones(3, bool))).tolist() == [2, 1, 0]
