"""Scripted demonstrations of "put the socket on top of the bolt" and the ATG policies learned from them.

The scripted demonstrator stands in for the teleoperator (000 §III-B1): it may read ground truth (the socket
tip and bolt top sites), the learner may not. Each demonstration has three keyframes:

    t = 0  ratchet held at its (seeded) in-hand pose, bolt platform at its (seeded) offset
    t = 1  after the a_VV step: socket tip on the bolt axis, `approach_height_m` above the bolt top
    t = 2  after the a_RP step (body frame): the hand lowered so the socket seats on the bolt

From the first n demonstrations the a_VV is learned by `atgjax.learn.learn_visual_visual` (n = 1: stability +
proximity; n >= 2: lowest-variance pairs, 000 §III-C2) and the seating drop by `learn_robot_proprio`; the
tool and target aspects of every demonstration used fill the policy's aspect bank.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from atgjax.aspects import AspectBank
from atgjax.graph import shortest_path
from atgjax.learn import Demonstration, Step, build_atg
from atgjax.learn.distill import STABILITY_TOL_M
from atgjax.sim.render import camera_intrinsics
from atgjax.sim.scenes import DIMENSIONS
from atgjax.sim.sensors import ROBOT_FRAMES
from atgjax.sim.truth import bolt_position, socket_position
from atgjax.perception import observation_aspects
from atgjax.studies.pipeline import TARGET_LABEL, TOOL_LABEL, VVPolicy


def _pad_rows(rows: np.ndarray, n: int) -> np.ndarray:
    return np.concatenate([rows, np.repeat(rows[-1:], n - rows.shape[0], axis=0)]) if rows.shape[0] < n else rows


def record_demonstrations(sim, perturbations: np.ndarray, batch: int, approach_height_m: float,
                          press_m: float, servo_passes: int = 2):
    """Record scripted demonstrations (batched, padded to `batch` worlds so every stage reuses its compile).

    Args:
      sim: `SocketSim`.
      perturbations: (D, 5) rows (r_x, r_y, r_theta, b_x, b_y) of the demonstrations.
      batch: the trial chunk size (D <= batch).
      approach_height_m: socket tip height above the bolt top at the end of the a_VV step.
      press_m: the seating drop goes this far below the seated height (the hand presses the socket down).
      servo_passes: closed-loop passes of the demonstrator on ground truth (removes the grasp's sag).

    Returns:
      (list of D `Demonstration`, dict of per-keyframe views: "rgb" (T, D, H, W, 3), "geom_id" (T, D, H, W)).
    """
    d_count = perturbations.shape[0]
    if d_count > batch:
        raise ValueError(f"perturbations: {d_count} demonstrations do not fit a batch of {batch}")
    worlds = sim.make(_pad_rows(np.asarray(perturbations, np.float64), batch))
    keyframes, views = [], []
    obs, view = sim.observe(worlds, 1000)
    keyframes.append(obs), views.append(view)
    for _ in range(servo_passes):  # the teleoperator looks at the real socket and bolt
        target = np.asarray(bolt_position(sim.model, worlds.data)) + np.array([0.0, 0.0, approach_height_m])
        delta = target - np.asarray(socket_position(sim.model, worlds.data))
        worlds = sim.move(worlds, delta, sim.lcfg.move_steps)
    obs, view = sim.observe(worlds, 1001)
    keyframes.append(obs), views.append(view)
    drop = approach_height_m + DIMENSIONS["bolt_height_above_plate"] + press_m
    worlds = sim.move(worlds, np.tile([0.0, 0.0, -drop], (batch, 1)), sim.lcfg.move_steps)
    for _ in range(sim.lcfg.seat_rollouts - 1):
        worlds = sim.move(worlds, np.zeros((batch, 3)), sim.lcfg.move_steps)
    obs, view = sim.observe(worlds, 1002)
    keyframes.append(obs), views.append(view)

    stacked = jax.tree_util.tree_map(lambda *xs: np.stack([np.asarray(x) for x in xs], axis=1), *keyframes)  # (B, T)
    camera = camera_intrinsics(sim.mjx_model, sim.pcfg.camera, sim.pcfg.width, sim.pcfg.height)
    steps = (Step("VV", hand="right_palm", label="socket over the bolt"),
             Step("RP", hand="right_palm", reference="body", label="seat the socket"))
    demos = []
    for i in range(d_count):
        kf = jax.tree_util.tree_map(lambda x: x[i], stacked)
        meta = {"perturbation": [float(v) for v in perturbations[i]], "scripted": True,
                "approach_height_m": approach_height_m, "press_m": press_m}
        demos.append(Demonstration("socket_placement", ROBOT_FRAMES, kf, steps, camera=camera, meta=meta))
    view_arrays = {"rgb": np.stack([np.asarray(v.rgb[:d_count]) for v in views]),
                   "geom_id": np.stack([np.asarray(v.geom_id[:d_count]) for v in views])}
    return demos, view_arrays


def learn_policy(demos: list[Demonstration], n_pairs: int, bank_capacity: int, stability_tol_m: float = STABILITY_TOL_M):
    """The a_VV policy of the ATG built from `demos` (one: single-demonstration ATG; several: distilled).

    The ATG is built by `atgjax.learn.build_atg` (tool, target and interaction aspects, the paired a_VV edges,
    the seating a_RP); the a_VV edge is selected by planning (`atgjax.graph.shortest_path` from the tool node
    to the interaction node with both source nodes observed) and its `VisualVisual` action becomes the policy.

    Returns:
      (VVPolicy, VVSelection, seat offset (3,) world metres).
    """
    built = build_atg(demos, learn_kwargs={0: {"n_pairs": n_pairs, "stability_tol_m": stability_tol_m}})
    atg, nodes0 = built.atg, built.step_nodes[0]
    # Plan: the shortest path from the tool node to the interaction node with the tool and the target
    # observed is the a_VV edge (the ATG of this task has one; planning checks it is executable).
    path = shortest_path(atg, nodes0["src"], nodes0["dst"], observed={nodes0["src"], nodes0["target"]})
    if not path:
        raise ValueError("demos: the ATG has no executable path from the tool node to the interaction node")
    action = atg.edges[path[0]].action
    selection = built.selections[0]
    rp = built.actions[1]
    seat = np.asarray(rp.offset_pos[0], np.float32)
    aspects, labels = [], []
    for demo, nodes in zip(demos, selection.nodes):
        kf = jax.tree_util.tree_map(jnp.asarray, demo.keyframe(0))
        asp = observation_aspects(kf)
        for c, label in ((nodes.src, TOOL_LABEL), (nodes.target, TARGET_LABEL)):
            aspects.append(jax.tree_util.tree_map(lambda x: np.asarray(x[c]), asp))
            labels.append(label)
    if len(aspects) > bank_capacity:
        raise ValueError(f"bank_capacity: {len(aspects)} aspects do not fit {bank_capacity}")
    stacked = jax.tree_util.tree_map(lambda *xs: np.stack(xs), *aspects)
    bank = AspectBank.from_stacked(stacked, bank_capacity, node_ids=np.asarray(labels, np.int32))
    bank_label = np.full((bank_capacity,), -1, np.int32)
    bank_label[: len(labels)] = labels
    policy = VVPolicy(
        tool_ids=jnp.asarray(action.tool_ids, jnp.int32), target_ids=jnp.asarray(action.target_ids[:, 0], jnp.int32),
        valid=jnp.asarray(action.tool_valid, bool) & jnp.asarray(action.target_valid[:, 0], bool), offsets=jnp.asarray(action.offset, jnp.float32), bank=bank,
        bank_label=jnp.asarray(bank_label), seat_offset=jnp.asarray(seat, jnp.float32))
    return policy, selection, seat
