"""The socket-placement task (000 §III-D, §IV-D) on the agent loop, batched over worlds.

A learned socket ATG (`VVPolicy`: its a_VV edge, the tool / target aspects of its demonstrations and the
seating drop) becomes an `atgjax.agent.Task` (`socket_task`): tool node 0 and target node 1 linked by the a_VV
to the interaction node 2, the seating a_RP (with the structural search) to the seated node 3, the goal. A trial
is `atgjax.agent.run_batch` on the right hand (`atgjax.agent.HandBody`): every step observes, updates the Bayes
filter, plans from the MAP nodes and executes the first edge's action through MJX physics (`agent_trials`);
`SocketSim.agent_sweep` runs every trial under every ATG of a sweep as one jitted, vmapped program, the trial
axis sharded over devices (`atgjax.studies.sharding.sharded_map`).

`vv_command` is one a_VV iteration in closed form for one world and one policy (joint MAP of two distinct
clusters → goals g_m = xyz(target feature m) + offset_m → the φ_V minimiser over the hand translation); it is
differentiable in the offsets and is what the offset refinement (`atgjax.studies.refine`) runs.

Simplifications (stated in the report): the hand is translated only (its orientation is the grasp's, as in the
demonstrations); the bolt platform is static. After the seating drop the structural search
(`atgjax.actions.search`, when `LoopConfig.search` is set) runs as a controller inside one more rollout.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from atgjax.actions.search import SearchConfig, SpiralSearch
from atgjax.actions.translation import pair_translation
from atgjax.actions.types import KIND_RP, KIND_VV
from atgjax.aspects import AspectBank, log_likelihood
from atgjax.sim.rollout import rollout
from atgjax.sim.scenes import name_id
from atgjax.sim.sensors import FRAME_INDEX
from atgjax.sim.worlds import Perturbation, make_worlds
from atgjax.perception import PerceptionConfig, PerceptionParams, observation_aspects, observe

TOOL_LABEL, TARGET_LABEL = 0, 1
FRAME_INDEX_RIGHT_PALM = FRAME_INDEX["right_palm"]


@struct.dataclass
class VVPolicy:
    """The a_VV edge of one ATG and the aspects of its tool / target nodes (a pytree; stack over ATGs).

    Attributes:
      tool_ids: (M, 3) int32 tool features v; target_ids: (M, 3) int32 target features v'; valid: (M,).
      offsets: (M, 3) float32 world frame, metres: goal(v_m) = xyz(v'_m) + offsets[m].
      bank: AspectBank of the tool and target aspects of the ATG's demonstrations.
      bank_label: (S,) int32 TOOL_LABEL / TARGET_LABEL per bank slot (-1 empty).
      seat_offset: (3,) float32 the a_RP drop that seats the socket (world, metres).
    """

    tool_ids: jnp.ndarray
    target_ids: jnp.ndarray
    valid: jnp.ndarray
    offsets: jnp.ndarray
    bank: AspectBank
    bank_label: jnp.ndarray
    seat_offset: jnp.ndarray


def assign_clusters(obs, policy: VVPolicy):
    """Joint MAP assignment of two distinct clusters to the tool node and the target node (uniform prior).

    Each cluster's log-likelihood against the bank (eqs. 1-8) is maximised over the tool slots and over the
    target slots; the pair (tool cluster, target cluster), tool != target, with the largest sum wins (a
    cluster-by-cluster MAP could label both clusters "tool" and leave the a_VV without a target).

    Returns:
      tool_c, target_c: () int32 cluster slots; ok: () bool both observed (the a_VV edge is executable).
    """
    loglik = log_likelihood(observation_aspects(obs), policy.bank)  # (C, S)
    loglik = jnp.where(obs.cluster_valid[:, None], loglik, -jnp.inf)
    tool = jnp.max(jnp.where((policy.bank_label == TOOL_LABEL)[None, :], loglik, -jnp.inf), axis=1)  # (C,)
    target = jnp.max(jnp.where((policy.bank_label == TARGET_LABEL)[None, :], loglik, -jnp.inf), axis=1)
    c = loglik.shape[0]
    pair = tool[:, None] + target[None, :]
    pair = jnp.where(jnp.eye(c, dtype=bool), -jnp.inf, pair)
    flat = jnp.argmax(pair.reshape(-1))
    tool_c, target_c = flat // c, flat % c
    ok = jnp.isfinite(pair.reshape(-1)[flat])
    return tool_c.astype(jnp.int32), target_c.astype(jnp.int32), ok


def vv_command(obs, policy: VVPolicy, offsets=None, combine: str = "mean", consensus_m: float = 0.005):
    """One a_VV iteration for one world: the hand translation that brings the tool features to their goals.

    Args:
      obs: one world's `Observation` (C clusters).
      policy: `VVPolicy`.
      offsets: (M, 3) optional replacement for policy.offsets (differentiable; used by the refinement).
      combine, consensus_m: how the pairs' translations are combined (`combine_pair_moves`).

    Returns:
      delta: (3,) hand translation, world, metres (0 when the edge cannot run); ok: () bool;
      n_pairs: () int32 pairs that took part.
    """
    offsets = policy.offsets if offsets is None else offsets
    tool_c, target_c, ok = assign_clusters(obs, policy)
    tool = (obs.feature_ids[tool_c], obs.feature_xyz[tool_c], obs.feature_valid[tool_c])
    target = (obs.feature_ids[target_c], obs.feature_xyz[target_c], obs.feature_valid[target_c])
    ref_ids = policy.target_ids[:, None, :]
    delta, found, n = pair_translation(policy.tool_ids, ref_ids, jnp.ones(ref_ids.shape[:2], bool), offsets,
                                       policy.valid, tool, target, combine, consensus_m)
    ok = ok & found
    return jnp.where(ok, delta, 0.0), ok, n


@dataclasses.dataclass(frozen=True)
class LoopConfig:
    """Static knobs of the trial loop (the defaults are the socket study's: `socket_config.default_config` reads
    them from here; `socket_config.loop_config` builds one from a resolved config).

    Attributes:
      max_iterations: a_VV executions at most (observe → move), each with a fresh observation.
      settle_steps: physics steps that settle a new world's grasp before anything is observed (`SocketSim.make`).
      converged_m: stop when the commanded translation is shorter than this, metres.
      gain: fraction of the translation applied per iteration.
      move_steps: physics steps for the position-controlled hand to settle after a move (5 ms each); every
        rollout has this length, so physics compiles once.
      seat_rollouts: rollouts of `move_steps` for the seating motion (the target is set once).
      seated_tol_m: seated when the socket tip is within this of its seated target (radial clearance 1.0 mm
        of the scene + 1.0 mm for contact/weld compliance).
      combine, consensus_m: how an a_VV combines its pairs' translations (`combine_pair_moves`).
      search: the structural search of the mating a_RP (`atgjax.actions.search`), None = the drop alone.
      search_ticks: controller ticks of the search's rollout (0 = enough for the whole spiral, a descent and a
        resumed check).
    """

    max_iterations: int = 4
    settle_steps: int = 50
    converged_m: float = 0.001
    gain: float = 1.0
    move_steps: int = 50
    seat_rollouts: int = 2
    seated_tol_m: float = 0.002
    combine: str = "consensus"
    consensus_m: float = 0.005
    search: SearchConfig | None = None
    search_ticks: int = 0

    def search_steps(self) -> int:
        """Physics steps of the structural search's rollout (0 = no search)."""
        if self.search is None:
            return 0
        ticks = self.search_ticks or (self.search.max_ticks() + self.search.descend_ticks + 2 * self.search.check_ticks)
        return int(ticks) * int(self.search.control_every)


class SocketSim:
    """Host-side driver: one scene, its perception and loop configuration, jitted batch stages.

    Every stage is jitted once per batch size (trials run in chunks of one size, demonstrations padded to it).
    `make`, `observe` and `move` are the batch stages the demonstrator and the refinement use; the study's
    trials run through `agent_sweep` (the agent loop, one jitted program per chunk of trials, no host round trip
    inside a call).
    """

    def __init__(self, model, pparams: PerceptionParams, pcfg: PerceptionConfig, lcfg: LoopConfig, seed: int = 0):
        from mujoco import mjx

        self.model = model
        self.mjx_model = mjx.put_model(model)
        self.pparams, self.pcfg, self.lcfg = pparams, pcfg, lcfg
        self.key = jax.random.PRNGKey(seed)
        self.slide_act = np.array([name_id(model, "actuator", n) for n in ("rh_x", "rh_y", "rh_z")], np.int32)
        # Model and parameters are jit arguments (not closed-over constants): small HLO, reusable compiles.
        self._observe = jax.jit(jax.vmap(lambda mm, d, pp, k: observe(mm, d, pp, k, pcfg), in_axes=(None, 0, None, None)))
        self.search = None if lcfg.search is None else SpiralSearch.create(model, lcfg.search)
        self.timings: dict[str, float] = {}

    def _tick(self, name, t0):
        self.timings[name] = self.timings.get(name, 0.0) + time.perf_counter() - t0

    def make(self, perturbations: np.ndarray):
        """Worlds for (B, 5) perturbation rows (r_x, r_y, r_theta, b_x, b_y), settled.

        The worlds start at rest with the ratchet grasped (`make_worlds`), then `settle_steps` physics steps
        with the hand's targets held bring the grasp to its steady state (the hand's and the compliant weld's
        sag under gravity, a few mm), so the first observation of a trial or a demonstration sees the tool
        where it stays. Without it the first a_VV move also absorbs the sag, and a demonstration's tool
        features (carried with the hand across the action) would encode it in the learned offsets.
        """
        t0 = time.perf_counter()
        p = np.asarray(perturbations, np.float32)
        w = make_worlds(self.model, Perturbation.create(p[:, 0:2], p[:, 2], p[:, 3:5]), mjx_model=self.mjx_model)
        jax.block_until_ready(w.eq_data)
        self._tick("make_worlds_s", t0)
        if self.lcfg.settle_steps > 0:
            w = self.move(w, np.zeros((w.n_worlds, 3), np.float32), self.lcfg.settle_steps)
        return w

    def observe(self, worlds, iteration: int = 0):
        t0 = time.perf_counter()
        out = self._observe(self.mjx_model, worlds.data, self.pparams, jax.random.fold_in(self.key, iteration))
        jax.block_until_ready(out)
        self._tick("perception_s", t0)
        return out

    def move(self, worlds, delta, n_steps: int):
        """Add `delta` (B, 3) to the right hand's position targets and simulate `n_steps` physics steps."""
        t0 = time.perf_counter()
        ctrl = worlds.data.ctrl.at[:, self.slide_act].add(jnp.asarray(delta, jnp.float32))
        worlds = worlds.replace(data=worlds.data.replace(ctrl=ctrl))
        with jax.default_matmul_precision(self.pcfg.precision):  # as the agent loop (reproducible across backends)
            worlds, _, _ = rollout(self.mjx_model, worlds, n_steps, record_every=n_steps)
        jax.block_until_ready(worlds.data.qpos)
        self._tick("physics_s", t0)
        return worlds

    approach_height_m = 0.01  # set by the study from the demonstration config

    def agent_episode(self) -> AgentEpisode:
        from atgjax.sim.scenes import DIMENSIONS

        lc = self.lcfg
        settle = max(int(lc.seat_rollouts) - 1, 0)
        body_static = (self.pcfg, tuple(int(i) for i in self.slide_act), int(lc.move_steps), settle,
                       int(lc.search_steps()), int(lc.search.control_every) if lc.search is not None else 5)
        return AgentEpisode(body_static, lc, name_id(self.model, "site", "socket_tip"),
                            name_id(self.model, "site", "bolt_top"), float(self.approach_height_m),
                            float(DIMENSIONS["bolt_height_above_plate"]))

    def agent_static(self, policies: list) -> AgentStatic:
        """`AgentStatic` with one `socket_task` per policy (None = the ATG has no a_VV edge: a task that never
        acts, shaped like the first learned one)."""
        from atgjax.agent import stack_tasks

        ref = next((p for p in policies if p is not None), None)
        if ref is None:
            raise ValueError("policies: no ATG has an a_VV edge")
        search = self.search is not None
        tasks = [socket_task(ref if p is None else p, search, learned=p is not None) for p in policies]
        return AgentStatic(self.mjx_model, self.pparams, self.key, self.search, stack_tasks(tasks))

    def agent_sweep(self, worlds, static: AgentStatic, chunk: int | None = None, mesh=None) -> dict[str, np.ndarray]:
        """Every trial of `worlds` (B) under every task of `static` on the agent loop (`agent_trials`), chunks of
        trials sharded over devices. Returns (B, A) arrays."""
        from atgjax.studies.sharding import sharded_map

        t0 = time.perf_counter()
        out = sharded_map(agent_trials_fn(self.agent_episode()), worlds, static, mesh=mesh, chunk_size=chunk,
                          batched=True)
        self._tick("episode_s", t0)
        return out


def _move_one(mjx_model, world, delta, slide_act, n_steps):
    """Add `delta` (3,) to one world's hand position targets and simulate n_steps (physics, MJX)."""
    ctrl = world.data.ctrl.at[jnp.asarray(slide_act)].add(delta)
    batch = jax.tree_util.tree_map(lambda x: x[None], world.replace(data=world.data.replace(ctrl=ctrl)))
    out, _, _ = rollout(mjx_model, batch, n_steps, record_every=n_steps)
    return jax.tree_util.tree_map(lambda x: x[0], out)


def search_outputs(sstate) -> dict:
    """The per-trial columns of a finished search: what the robot believes (`search_found`: it checked the
    socket seated), whether it searched at all (`search_needed`: the socket rested on something after the
    drop), spiral points visited and the final mode (`atgjax.actions.search.MODE_NAMES`)."""
    return {"search_found": sstate.found, "search_needed": sstate.blocked0, "search_points": sstate.points,
            "search_mode": sstate.mode}


# ------------------------------------------------------------------ the study on the agent loop (production path)

TOOL_NODE, TARGET_NODE, INTERACTION_NODE, SEATED_NODE = 0, 1, 2, 3


def socket_task(policy: VVPolicy, search: bool, *, learned: bool = True):
    """The `atgjax.agent.Task` of one learned socket ATG: its a_VV between the tool and target aspects (nodes 0
    and 1) into the interaction aspect (node 2) and the seating a_RP (body frame offset of the right palm) into
    the seated aspect (node 3, the goal), with the structural search on the a_RP when `search`.

    The memory is the policy's bank (the tool's and the target's aspects of every demonstration, tagged with
    their nodes). The interaction and seated nodes have no memorised aspect: the filter reaches them by
    predicting with the executed actions. `learned=False` gives a task with no usable edge (the agent never acts).
    """
    from atgjax.actions import REF_BODY, RobotProprio, VisualVisual
    from atgjax.agent import make_task
    from atgjax.graph import ATG

    palm = FRAME_INDEX_RIGHT_PALM
    valid = np.asarray(policy.valid, bool)
    g = ATG("socket", metadata={"task": "socket_on_bolt"})
    for name in ("tool", "target", "interaction", "seated"):
        g.add_node(None, name=name)
    vv = VisualVisual.create(np.asarray(policy.tool_ids), np.asarray(policy.target_ids)[:, None, :],
                             np.asarray(policy.offsets), frame_id=palm, target_valid=valid[:, None])
    g.add_visual_visual(TOOL_NODE, TARGET_NODE, INTERACTION_NODE, vv, name="socket over bolt")
    rp = g.add_edge(INTERACTION_NODE, SEATED_NODE,
                    RobotProprio.create([palm], np.asarray(policy.seat_offset)[None], reference=REF_BODY),
                    name="seat (structural search)" if search else "seat")
    datg = g.freeze(n_slots=int(valid.shape[0]), n_refs=1)
    if not learned:
        datg = datg.replace(edge_valid=jnp.zeros_like(datg.edge_valid))
    return make_task(datg, SEATED_NODE, policy.bank, search_edges=[rp] if search else [])


def agent_config(lc: LoopConfig):
    """The agent loop's knobs of a `LoopConfig`."""
    from atgjax.agent import AgentConfig

    return AgentConfig(max_repeats=int(lc.max_iterations), converged_m=float(lc.converged_m), gain=float(lc.gain),
                       combine=lc.combine, consensus_m=float(lc.consensus_m), distinct_nodes=True)


def agent_steps(lc: LoopConfig) -> int:
    """Agent steps of one trial: up to max_iterations a_VV executions, then the step that completes it and seats."""
    return int(lc.max_iterations) + 1


@dataclasses.dataclass(frozen=True)
class AgentEpisode:
    """Static description of one trial on the agent loop (hashable; the compiled program's key)."""

    body_static: tuple  # (pcfg, slide_act, move_steps, settle_rollouts, search_steps, search_every)
    lcfg: LoopConfig
    socket_site: int
    bolt_site: int
    approach_height_m: float
    seated_drop_m: float


@struct.dataclass
class AgentStatic:
    """Arrays shared by every trial of a sweep: the body's arrays and the A stacked tasks."""

    mjx_model: Any
    pparams: PerceptionParams
    key: jnp.ndarray
    search: SpiralSearch | None
    tasks: Any


def _agent_body(st: AgentStatic, ae: AgentEpisode):
    from atgjax.agent import HandBody

    pcfg, slide_act, move_steps, settle, search_steps, search_every = ae.body_static
    return HandBody(st.mjx_model, st.pparams, st.key, st.search, pcfg=pcfg, slide_act=slide_act,
                    move_steps=move_steps, settle_rollouts=settle, search_steps=search_steps,
                    search_every=search_every)


def agent_trials(worlds, st: AgentStatic, ae: AgentEpisode) -> dict:
    """b trials (a batch of worlds) under each of the A tasks of `st`: the agent loop for every (trial, task)
    as one batch (`atgjax.agent.run_batch`), outputs (b, A): socket_error_m (at the seating a_RP, Fig. 11's
    metric; at the end if it never ran), seated_error_m, success, iterations (a_VV executions), edge_ok (the a_VV
    could run at the first step), the search's columns, and "steps": the per-step record (b, A, T, ...)."""
    from atgjax.agent import run_batch

    lc = ae.lcfg
    b = jax.tree_util.tree_leaves(worlds)[0].shape[0]
    a = jax.tree_util.tree_leaves(st.tasks)[0].shape[0]
    rep = jax.tree_util.tree_map(lambda x: jnp.repeat(x, a, axis=0), worlds)  # (b * a): trial-major
    tasks = jax.tree_util.tree_map(lambda x: jnp.tile(x, (b,) + (1,) * (x.ndim - 1)), st.tasks)
    body = _agent_body(st, ae)
    up = jnp.asarray([0.0, 0.0, ae.approach_height_m], jnp.float32)

    def probe(w):  # ground truth for the metric only (the agent never reads it)
        return jnp.linalg.norm(w.data.site_xpos[ae.socket_site] - (w.data.site_xpos[ae.bolt_site] + up))

    with jax.default_matmul_precision(body.pcfg.precision):
        out_w, _, info = run_batch(rep, tasks, body, agent_config(lc), agent_steps(lc), probe=probe)
    kind = info["kind"]  # (T, b * a)
    is_rp = kind == KIND_RP
    seated_step = jnp.argmax(is_rp, axis=0)
    seated = jnp.any(is_rp, axis=0)
    def pick(x):  # (T, B, ...) -> (B, ...) at each world's seating step
        idx = seated_step.reshape((1, -1) + (1,) * (x.ndim - 2))
        return jnp.take_along_axis(x, idx, axis=0)[0]

    err = jnp.where(seated, pick(info["probe"]), jax.vmap(probe)(out_w))
    target = out_w.data.site_xpos[:, ae.bolt_site] - jnp.asarray([[0.0, 0.0, ae.seated_drop_m]], jnp.float32)
    seated_err = jnp.linalg.norm(out_w.data.site_xpos[:, ae.socket_site] - target, axis=-1)
    out = {"socket_error_m": err, "seated_error_m": seated_err, "success": seated_err <= lc.seated_tol_m,
           "iterations": jnp.sum(kind == KIND_VV, axis=0).astype(jnp.int32), "edge_ok": info["vv_ok"][0]}
    # The agent's record of every step (T steps on a trailing axis after (b, a)): MAP node per cluster, the
    # executed edge (-1 none) and its kind, the hand move, the Fig. 11 error before the step's action. What the
    # notebook shows step by step; it costs no extra compile (same program).
    steps = {"map_nodes": info["map_nodes"], "edge": info["edge"], "kind": info["kind"], "move": info["move"],
             "error_m": info["probe"]}
    out["steps"] = jax.tree_util.tree_map(lambda x: jnp.moveaxis(x, 0, 1), steps)  # (B, T, ...)
    if "search" in info:
        sst = jax.tree_util.tree_map(pick, info["search"])
        out.update({k: jnp.where(seated, v, jnp.zeros_like(v)) for k, v in search_outputs(sst).items()})
    return jax.tree_util.tree_map(lambda x: x.reshape((b, a) + x.shape[1:]), out)


_AGENT_FNS: dict = {}


def agent_trials_fn(ae: AgentEpisode):
    """`fn(worlds, static)` for `sharded_map(..., batched=True)`, one object per `AgentEpisode`."""
    if ae not in _AGENT_FNS:
        _AGENT_FNS[ae] = lambda worlds, st: agent_trials(worlds, st, ae)
    return _AGENT_FNS[ae]
