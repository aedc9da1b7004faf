"""The socket-placement trial loop (000 §III-D, §IV-D), batched over worlds.

One a_VV iteration for every world of a batch (`vv_command`, pure and vmapped):

    observation (C clusters of hierarchical features, world frame)
      → aspects → log-likelihood against the bank of the ATG's tool / target aspects → MAP node per cluster
      → the planner's a_VV edge is executable iff a cluster maps to the tool node and another to the target
      → goals g_m = xyz(target feature m) + offset_m (`atgjax.actions.goals_from_features`)
      → φ_V = Σ_m |v_m + t − g_m|² minimised over the hand translation t (tool features move rigidly with
        the hand): t = mean_m (g_m − v_m)
      → hand position targets += gain · t, physics (`atgjax.sim.rollout`) until the hand settles

The study runs `episode` (one trial, every ATG; vmapped over trials and ATGs, jitted once, the trial axis
sharded by `sharded_map` via `SocketSim.sweep`): it repeats the step with refreshed observations up to
max_iterations (a `lax.scan`; converged worlds get zero moves), then seats the socket with the demonstrated
a_RP drop (physics with socket–bolt contacts). `SocketSim.run_trials` is the same loop stepped from the host
(one round trip per iteration); the tests check that both agree.

Simplifications (stated in the report): the hand is translated only (its orientation is the grasp's, as
in the demonstrations); the bolt platform is static, so its features are re-observed with the tool's at
every iteration but only the tool cluster's assignment can change. After the seating drop the structural
search (`atgjax.actions.search`, when `LoopConfig.search` is set) runs as a controller inside one more rollout.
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
from atgjax.sim.truth import bolt_position, is_seated, socket_error, socket_position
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
    """Static knobs of the trial loop.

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

    max_iterations: int = 2
    settle_steps: int = 50
    converged_m: float = 0.002
    gain: float = 1.0
    move_steps: int = 50
    seat_rollouts: int = 2
    seated_tol_m: float = 0.002
    combine: str = "mean"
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
    The study runs whole episodes through `sweep` (one fused `lax.scan` over the a_VV iterations and the seating,
    no host round trip inside a call); `run_trials` is the stage-by-stage form (the host loops between stages:
    one round trip per a_VV iteration, never per physics step), kept as the readable reference and for the
    trial-by-trial benchmark baseline.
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
        self._command = jax.jit(jax.vmap(lambda o, p: vv_command(o, p, combine=lcfg.combine, consensus_m=lcfg.consensus_m),
                                         in_axes=(0, None)))
        self.search = None if lcfg.search is None else SpiralSearch.create(model, lcfg.search)
        self._search = None if self.search is None else jax.jit(jax.vmap(
            lambda mm, w, r, on: _search_one(mm, w, self.search, r, on, lcfg), in_axes=(None, 0, 0, None)))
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
        with jax.default_matmul_precision(self.pcfg.precision):  # as `episode` (reproducible across backends)
            worlds, _, _ = rollout(self.mjx_model, worlds, n_steps, record_every=n_steps)
        jax.block_until_ready(worlds.data.qpos)
        self._tick("physics_s", t0)
        return worlds

    def command(self, obs, policy: VVPolicy):
        t0 = time.perf_counter()
        out = self._command(obs, policy)
        jax.block_until_ready(out)
        self._tick("plan_and_goals_s", t0)
        return out

    def run_trials(self, worlds, policy: VVPolicy, obs0=None) -> dict[str, np.ndarray]:
        """The a_VV loop and the seating for a batch of worlds under one ATG's policy.

        Args:
          worlds: `Worlds` (B) at their start states.
          policy: `VVPolicy` (unbatched, shared by the batch).
          obs0: the start states' observations (shared across ATGs), or None to observe here.

        Returns:
          dict of (B,) arrays: socket_error_m (after the a_VV, to the socket centred over the bolt at the
          demonstrated approach height), seated_error_m (after seating, to the seated pose), success (seated),
          iterations, edge_ok (the a_VV edge could run at the first iteration).
        """
        lc = self.lcfg
        b = worlds.n_worlds
        obs = obs0 if obs0 is not None else self.observe(worlds, 0)[0]
        done = np.zeros(b, bool)
        last = np.full(b, np.inf)
        iterations = np.zeros(b, np.int32)
        edge_ok0 = None
        for it in range(lc.max_iterations):
            if it > 0:
                obs = self.observe(worlds, it)[0]
            delta, ok, _ = self.command(obs, policy)
            delta, ok = np.asarray(delta), np.asarray(ok)
            if edge_ok0 is None:
                edge_ok0 = ok.copy()
            size = np.linalg.norm(delta, axis=1)
            done |= ~ok | (size < lc.converged_m) | (size > last)  # as `closed_loop`
            if done.all():
                break
            active = ~done
            last = np.where(active, size, last)
            iterations += active.astype(np.int32)
            step = np.where(active[:, None], lc.gain * delta, 0.0)
            worlds = self.move(worlds, step, lc.move_steps)
        approach = self.approach_target(worlds, policy)
        err_pre = np.linalg.norm(np.asarray(socket_position(self.model, worlds.data)) - approach, axis=1)
        rest = None
        if self.search is not None:
            rest = jax.vmap(self.search.wrist)(worlds.data)
        seat = np.broadcast_to(np.asarray(policy.seat_offset, np.float32), (b, 3))
        worlds = self.move(worlds, seat, lc.move_steps)
        for _ in range(lc.seat_rollouts - 1):
            worlds = self.move(worlds, np.zeros_like(seat), lc.move_steps)
        extra = {}
        if self.search is not None:
            t0 = time.perf_counter()
            worlds, sstate = self._search(self.mjx_model, worlds, rest, jnp.any(policy.valid))
            jax.block_until_ready(worlds.data.qpos)
            self._tick("physics_s", t0)
            extra = {k: np.asarray(v) for k, v in search_outputs(sstate).items()}
        seated_err = np.asarray(socket_error(self.model, worlds.data))
        success = np.asarray(is_seated(self.model, worlds.data, lc.seated_tol_m))
        return {"socket_error_m": err_pre, "seated_error_m": seated_err, "success": success,
                "iterations": iterations, "edge_ok": edge_ok0, "worlds": worlds, **extra}

    def approach_target(self, worlds, policy: VVPolicy) -> np.ndarray:
        """Ground truth of the a_VV's end (evaluation only; the learner never reads it): the socket tip on the
        bolt axis, `approach_height_m` above the bolt top (the relation the demonstrator showed), (B, 3)."""
        top = np.asarray(bolt_position(self.model, worlds.data), np.float64)
        return top + np.array([0.0, 0.0, self.approach_height_m])[None, :]

    approach_height_m = 0.01  # set by the study from the demonstration config

    def episode_config(self) -> EpisodeConfig:
        from atgjax.sim.scenes import DIMENSIONS

        return EpisodeConfig(self.pcfg, self.lcfg, tuple(int(i) for i in self.slide_act),
                             name_id(self.model, "site", "socket_tip"), name_id(self.model, "site", "bolt_top"),
                             float(self.approach_height_m), float(DIMENSIONS["bolt_height_above_plate"]))

    def episode_static(self, policies: list) -> EpisodeStatic:
        """`EpisodeStatic` for a list of policies (None = the ATG has no a_VV edge: a policy that never
        moves and never seats, padded from the first learned one)."""
        ref = next((p for p in policies if p is not None), None)
        if ref is None:
            raise ValueError("policies: no ATG has an a_VV edge")
        idle = ref.replace(valid=jnp.zeros_like(ref.valid), seat_offset=jnp.zeros_like(ref.seat_offset))
        return EpisodeStatic(self.mjx_model, self.pparams, stack_policies([idle if p is None else p for p in policies]),
                             self.key, self.search)

    def sweep(self, worlds, static: EpisodeStatic, chunk: int | None = None, mesh=None) -> dict[str, np.ndarray]:
        """Every trial of `worlds` (B) under every ATG of `static` through one jitted, vmapped program, the
        trial axis sharded over devices (`atgjax.studies.sharding.sharded_map`). Returns (B, A) arrays."""
        from atgjax.studies.sharding import sharded_map

        t0 = time.perf_counter()
        out = sharded_map(episode_fn(self.episode_config()), worlds, static, mesh=mesh, chunk_size=chunk)
        self._tick("episode_s", t0)
        return out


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


def stack_policies(policies: list[VVPolicy]) -> VVPolicy:
    """Stack policies of equal capacities along a new leading axis (for vmapping over ATGs)."""
    return jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *policies)


def to_numpy(tree) -> Any:
    return jax.tree_util.tree_map(np.asarray, tree)


# ------------------------------------------------------------------ the fused trial (one jitted program)


@dataclasses.dataclass(frozen=True)
class EpisodeConfig:
    """Static description of one fused trial (hashable: the compiled program is keyed by it).

    Attributes:
      pcfg, lcfg: perception and loop configurations.
      slide_act: (3,) actuator ids of the right hand's x / y / z slides.
      socket_site, bolt_site: site ids of `socket_tip` and `bolt_top`.
      approach_height_m: the demonstrated a_VV end height of the socket tip above the bolt top.
      seated_drop_m: bolt height above the plate (seated tip = bolt top − this).
    """

    pcfg: PerceptionConfig
    lcfg: LoopConfig
    slide_act: tuple
    socket_site: int
    bolt_site: int
    approach_height_m: float
    seated_drop_m: float


@struct.dataclass
class EpisodeStatic:
    """Arrays shared by every trial of a sweep (replicated over devices): the scene, perception and the A
    stacked ATG policies (`stack_policies`), and the base PRNG key."""

    mjx_model: Any
    pparams: PerceptionParams
    policies: VVPolicy
    key: jnp.ndarray
    search: SpiralSearch | None = None


def _move_one(mjx_model, world, delta, slide_act, n_steps):
    """Add `delta` (3,) to one world's hand position targets and simulate n_steps (physics, MJX)."""
    ctrl = world.data.ctrl.at[jnp.asarray(slide_act)].add(delta)
    batch = jax.tree_util.tree_map(lambda x: x[None], world.replace(data=world.data.replace(ctrl=ctrl)))
    out, _, _ = rollout(mjx_model, batch, n_steps, record_every=n_steps)
    return jax.tree_util.tree_map(lambda x: x[0], out)


def closed_loop(world, obs0, observe_fn, command_fn, move_fn, measure_fn, seat_offset, n_iterations: int,
                n_seat: int, converged_m: float, gain: float):
    """The closed-loop a_VV followed by the demonstrated seating drop, as ONE `lax.scan` (one physics call site).

        phases k = 0 .. I + R − 1 (I = n_iterations, R = n_seat):
          k < I:  [observe (k > 0)] → command → move (nothing once converged or when the edge cannot run)
          k = I:  measure (the a_VV's end) → move by seat_offset
          k > I:  move by 0 (settle)

    000 §III-A5: the a_VV "is executed multiple times with updated visual feature locations on the grasped
    object until convergence": a world stops once its commanded translation is shorter than `converged_m`, or
    longer than its last executed one (diverging: the features no longer agree), or its edge cannot run; at most
    I executions. The phase index is unbatched, so the observation's `lax.cond`
    stays a real branch under vmap.

    Args:
      world: the state (any pytree); obs0: the first observation.
      observe_fn(world, k) -> obs; command_fn(obs) -> (delta (3,), ok ()); move_fn(world, delta (3,)) -> world;
      measure_fn(world) -> pytree; its value at k = I (before the seating move) is returned.
      seat_offset: (3,) the seating a_RP's move; gain: fraction of each command applied.

    Returns:
      (world, iterations () int32 executions, edge_ok () bool at the first iteration, measure_fn's value).
    """
    n_it, n_seat = int(n_iterations), int(n_seat)
    measured0 = jax.eval_shape(measure_fn, world)
    measured0 = jax.tree_util.tree_map(lambda sd: jnp.zeros(sd.shape, sd.dtype), measured0)

    def body(carry, k):
        w, obs, done, iters, ok0, measured, last = carry
        obs = jax.lax.cond((k > 0) & (k < n_it), lambda: observe_fn(w, k), lambda: obs)
        delta, ok = command_fn(obs)
        vv = k < n_it
        ok0 = jnp.where(k == 0, ok, ok0)
        # Stop before moving when converged (the command is under the tolerance), when the edge cannot run, or
        # when the command grew since the last execution: the feature error of a servo that works shrinks, so a
        # growing one means the re-observed features no longer agree with the last ones (e.g. the tool cluster
        # merged with the target's as it came close) and a further move would follow them away.
        size = jnp.linalg.norm(delta)
        done = jnp.where(vv, done | ~ok | (size < converged_m) | (size > last), done)
        active = vv & ~done
        last = jnp.where(active, size, last)
        now = measure_fn(w)
        measured = jax.tree_util.tree_map(lambda a, b: jnp.where(k == n_it, a, b), now, measured)
        move = jnp.where(active, gain * delta, 0.0)
        move = jnp.where(k == n_it, seat_offset, move)
        w = move_fn(w, move)
        return (w, obs, done, iters + active.astype(jnp.int32), ok0, measured, last), None

    init = (world, obs0, jnp.asarray(False), jnp.asarray(0, jnp.int32), jnp.asarray(False), measured0,
            jnp.asarray(jnp.inf, jnp.float32))
    (w, _, _, iters, ok0, measured, _), _ = jax.lax.scan(body, init, jnp.arange(n_it + n_seat))
    return w, iters, ok0, measured


def _search_one(mjx_model, world, search: SpiralSearch, rest, enabled, lc: LoopConfig):
    """The structural search's rollout for one world after the seating drop (sensors fresh at every tick).

    Args: rest: (6,) wrist force and torque with the tool hanging free; enabled: () bool (False: the search idles).
    Returns: (world, `SearchState`).
    """
    state = search.start(world.data, rest[:3], rest[3:], enabled)
    batch = jax.tree_util.tree_map(lambda x: x[None], world)
    ce = int(lc.search.control_every)
    out, sstate, _ = rollout(mjx_model, batch, lc.search_steps(), controller=search,
                             controller_state=jax.tree_util.tree_map(lambda x: x[None], state), control_every=ce,
                             record_every=ce)
    return jax.tree_util.tree_map(lambda x: x[0], out), jax.tree_util.tree_map(lambda x: x[0], sstate)


def search_outputs(sstate) -> dict:
    """The per-trial columns of a finished search: what the robot believes (`search_found`: it checked the
    socket seated), whether it searched at all (`search_needed`: the socket rested on something after the
    drop), spiral points visited and the final mode (`atgjax.actions.search.MODE_NAMES`)."""
    return {"search_found": sstate.found, "search_needed": sstate.blocked0, "search_points": sstate.points,
            "search_mode": sstate.mode}


def episode(world, st: EpisodeStatic, ec: EpisodeConfig):
    """One trial under every ATG of `st.policies`, fully on device (vmap it over trials).

        observe (shared by the ATGs) → per ATG, phases k = 0 .. I + R − 1 (I = max_iterations,
        R = seat_rollouts) of one `lax.scan`:
          k < I:  [observe (k > 0)] → a_VV command → physics
          k = I:  metric (socket vs its approach target) → a_RP seat drop → physics
          k > I:  physics (settle)
        → seated?

    Physics and the in-loop perception appear ONCE in the program (the phase index is the scan counter,
    unbatched, so the `lax.cond`s stay conditionals under vmap and skip the work they guard): compile time
    scales with one copy of each instead of one per call site. Same arithmetic as `SocketSim.run_trials`.

    Args:
      world: one world's `Worlds` entry (unbatched data and eq_data) at its start state.
      st: `EpisodeStatic` with A stacked policies; ec: `EpisodeConfig` (static).

    Returns:
      dict of (A,) arrays: socket_error_m, seated_error_m, success, iterations, edge_ok (first iteration).
    """
    with jax.default_matmul_precision(ec.pcfg.precision):  # every matmul/conv of the trial (read at trace time)
        return _episode(world, st, ec)


def _episode(world, st: EpisodeStatic, ec: EpisodeConfig):
    lc, m = ec.lcfg, st.mjx_model
    n_it, n_seat = int(lc.max_iterations), int(lc.seat_rollouts)
    if n_it < 1 or n_seat < 1:
        raise ValueError(f"ec.lcfg: expected max_iterations >= 1 and seat_rollouts >= 1, got {n_it}, {n_seat}")
    obs0, _ = observe(m, world.data, st.pparams, jax.random.fold_in(st.key, 0), ec.pcfg)  # as SocketSim.observe
    up = jnp.asarray([0.0, 0.0, ec.approach_height_m], jnp.float32)

    def per_atg(policy):
        def observe_fn(w, k):
            return observe(m, w.data, st.pparams, jax.random.fold_in(st.key, k), ec.pcfg)[0]

        def command_fn(obs):
            delta, ok, _ = vv_command(obs, policy, combine=lc.combine, consensus_m=lc.consensus_m)
            return delta, ok

        def measure_fn(w):  # the a_VV's end (Fig. 11's metric) and the wrist load with the tool hanging free
            err = jnp.linalg.norm(w.data.site_xpos[ec.socket_site] - (w.data.site_xpos[ec.bolt_site] + up))
            rest = jnp.zeros((6,), jnp.float32) if st.search is None else st.search.wrist(w.data)
            return err, rest

        def move_fn(w, delta):
            return _move_one(m, w, delta, ec.slide_act, lc.move_steps)

        w, iters, ok0, (err, rest) = closed_loop(world, obs0, observe_fn, command_fn, move_fn, measure_fn,
                                                 policy.seat_offset, n_it, n_seat, lc.converged_m, lc.gain)
        out = {}
        if st.search is not None:  # the mating a_RP's structural search (an edge whose policy learned nothing: idle)
            w, sstate = _search_one(m, w, st.search, rest, jnp.any(policy.valid), lc)
            out = search_outputs(sstate)
        seated_target = w.data.site_xpos[ec.bolt_site] - jnp.asarray([0.0, 0.0, ec.seated_drop_m], jnp.float32)
        seated_err = jnp.linalg.norm(w.data.site_xpos[ec.socket_site] - seated_target)
        return {"socket_error_m": err, "seated_error_m": seated_err, "success": seated_err <= lc.seated_tol_m,
                "iterations": iters, "edge_ok": ok0, **out}

    return jax.vmap(per_atg)(st.policies)


_EPISODE_FNS: dict = {}


def episode_fn(ec: EpisodeConfig):
    """The per-trial function `fn(world, static)` for `sharded_map`, one object per `EpisodeConfig` (so every
    sweep of a process, and the benchmark's sequential baseline, reuse one compiled program)."""
    if ec not in _EPISODE_FNS:
        _EPISODE_FNS[ec] = lambda world, st: episode(world, st, ec)
    return _EPISODE_FNS[ec]


_SEQUENTIAL: dict = {}


def run_sequential(worlds, st: EpisodeStatic, ec: EpisodeConfig, device=None) -> dict[str, np.ndarray]:
    """The same episode trial by trial (one trial per jitted call; the benchmark's baseline).

    Args:
      worlds: `Worlds` (B); st, ec: as `episode`.
      device: run on this `jax.Device` (e.g. `jax.devices("cpu")[0]`: the trial-by-trial CPU baseline of
        `atgjax bench sweep`); None = the default device.
    """
    if ec not in _SEQUENTIAL:
        _SEQUENTIAL[ec] = jax.jit(lambda w, s: episode(w, s, ec))
    fn = _SEQUENTIAL[ec]
    if device is not None:
        st = jax.device_put(st, device)
    outs = []
    for i in range(worlds.n_worlds):
        w = jax.tree_util.tree_map(lambda x: x[i], worlds)
        if device is not None:
            w = jax.device_put(w, device)
        outs.append(jax.tree_util.tree_map(np.asarray, jax.block_until_ready(fn(w, st))))
    return jax.tree_util.tree_map(lambda *xs: np.stack(xs), *outs)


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
    could run at the first step) and the search's columns."""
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
