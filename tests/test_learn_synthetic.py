"""Synthetic demonstrations for the learn tests (geometric stand-ins for rendered scenes), plus their checks.

Socket on bolt: a ratchet held in the right hand at a perturbed in-hand pose (offset r_xy, angle r_θ about z)
is moved so that its socket sits on the bolt (socket centre = bolt top + clearance), the bolt platform at a
perturbed position. Features are exact points on the parts, plus Gaussian noise.

Ratchet in tool holder: the ratchet sits in a holder at a varying place along the holder's slot; the hand
moves to a fixed pregrasp pose relative to the ratchet (a_RV).
"""

from __future__ import annotations

import numpy as np

from atgjax.learn import Demonstration, Step, make_observation, stack_observations

FRAMES = ("right_palm", "right_index_tip", "right_thumb_tip", "body")
K = 12
CLEARANCE = 0.002  # socket centre above the bolt top, metres

# Ratchet, in its own frame (origin at the grip point): handle along +x, socket at x = 0.20 pointing down.
SOCKET_CENTRE = np.array([0.20, 0.0, -0.03])
RATCHET_POINTS = np.concatenate([
    SOCKET_CENTRE[None] + np.array([[0, 0, 0], [0.003, 0, 0], [-0.003, 0, 0], [0, 0.003, 0]]),  # 4 socket
    np.stack([np.linspace(-0.02, 0.15, 8), np.linspace(-0.01, 0.01, 8), np.zeros(8)], 1),  # 8 handle
])
SOCKET_SLOTS = np.arange(4)
RATCHET_IDS = np.array([[i, -1, -1] for i in range(4)] + [[10 + i, -1, -1] for i in range(8)], np.int32)
# Bolt platform, relative to the platform origin: bolt top centre + 3 bolt points, 8 plate points.
BOLT_TOP = np.array([0.0, 0.0, 0.05])
PLATFORM_POINTS = np.concatenate([
    BOLT_TOP[None] + np.array([[0, 0, 0], [0.004, 0, 0], [0, 0.004, 0], [0, 0, -0.02]]),
    np.stack([np.repeat([-0.05, 0.05], 4), np.tile([-0.05, -0.02, 0.02, 0.05], 2), np.zeros(8)], 1),
])
PLATFORM_IDS = np.array([[30 + i, -1, -1] for i in range(4)] + [[40 + i, -1, -1] for i in range(8)], np.int32)
BOLT_NOMINAL = np.array([0.5, -0.2, 0.0])


def rot_z(theta):
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def hand_frames(palm):
    pos = np.stack([palm, palm + [0.02, 0.03, -0.02], palm + [0.02, -0.03, -0.02], np.zeros(3)])
    return pos, np.tile(np.eye(3), (4, 1, 1))


def ratchet_world(hand_pos, r_xy, r_theta):
    """World points of the ratchet held at in-hand offset r_xy (2,), angle r_theta (hand axes = world axes)."""
    return hand_pos[None] + np.concatenate([r_xy, [0.0]])[None] + RATCHET_POINTS @ rot_z(r_theta).T


def socket_world(hand_pos, r_xy, r_theta):
    return hand_pos + np.concatenate([r_xy, [0.0]]) + rot_z(r_theta) @ SOCKET_CENTRE


def _cluster(points, ids, rng, noise, k=K):
    n = points.shape[0]
    xyz = np.zeros((k, 3))
    xyz[:n] = points + rng.normal(0.0, noise, points.shape)
    out_ids = -np.ones((k, 3), np.int32)
    out_ids[:n] = ids
    valid = np.zeros((k,), bool)
    valid[:n] = True
    level = np.where(out_ids[:, 1] < 0, 5, np.where(out_ids[:, 2] < 0, 4, 3))
    return out_ids, level, xyz, valid


def _obs(clusters, palm, holding, n_clusters=2):
    k = max(c[0].shape[0] for c in clusters)
    ids = -np.ones((n_clusters, k, 3), np.int32)
    level = np.full((n_clusters, k), 5)
    xyz = np.zeros((n_clusters, k, 3))
    valid = np.zeros((n_clusters, k), bool)
    for i, (ci, cl, cx, cv) in enumerate(clusters):
        ids[i, : ci.shape[0]], level[i, : ci.shape[0]], xyz[i, : ci.shape[0]], valid[i, : ci.shape[0]] = ci, cl, cx, cv
    uv = xyz[..., :2] * 100.0 + 50.0  # any deterministic stand-in projection
    fpos, frot = hand_frames(palm)
    hold = np.array([holding, False, False, False])
    return make_observation(ids, level, np.ones(valid.shape), xyz, valid, fpos, feature_uv=uv, frame_rot=frot,
                            holding=hold, force=np.array([0.0, 0.0, -1.0]))


DISTRACTOR = np.array([[0.8, 0.3, 0.02], [0.82, 0.3, 0.02], [0.8, 0.32, 0.04]])
DISTRACTOR_IDS = np.array([[50, -1, -1], [51, -1, -1], [50, 0, -1]], np.int32)


def socket_demo(r_xy=(0.0, 0.0), r_theta=0.0, b_xy=(0.0, 0.0), seed=0, noise=0.0005, holding=True,
                distractor=False):
    """A two-keyframe a_VV demonstration: ratchet held above the table, then socket on the bolt
    (plus, with `distractor`, a third object far away that no step uses)."""
    rng = np.random.default_rng(seed)
    r_xy, b_xy = np.asarray(r_xy, float), np.asarray(b_xy, float)
    bolt = BOLT_NOMINAL + np.concatenate([b_xy, [0.0]])
    platform = bolt[None] + PLATFORM_POINTS
    palm0 = np.array([0.3, -0.1, 0.3])
    # Demonstrator (ground truth): place the socket centre at bolt top + clearance.
    goal_socket = bolt + BOLT_TOP + [0, 0, CLEARANCE]
    palm1 = palm0 + goal_socket - socket_world(palm0, r_xy, r_theta)
    extra = [_cluster(DISTRACTOR, DISTRACTOR_IDS, rng, noise)] if distractor else []
    nc = 3 if distractor else 2
    before = _obs([_cluster(ratchet_world(palm0, r_xy, r_theta), RATCHET_IDS, rng, noise),
                   _cluster(platform, PLATFORM_IDS, rng, noise)] + extra, palm0, holding, n_clusters=nc)
    # After: ratchet and bolt in contact form one cluster: the 8 nearest features of each part.
    merged_pts = np.concatenate([ratchet_world(palm1, r_xy, r_theta)[:6], platform[:6]])
    merged_ids = np.concatenate([RATCHET_IDS[:6], PLATFORM_IDS[:6]])
    after = _obs([_cluster(merged_pts, merged_ids, rng, noise)] + extra, palm1, holding, n_clusters=nc)
    meta = {"r_xy": r_xy.tolist(), "r_theta": float(r_theta), "b_xy": b_xy.tolist(), "seed": seed}
    return Demonstration("socket_on_bolt", FRAMES, stack_observations([before, after]),
                         (Step("VV", hand="right_palm", label="socket on bolt"),), meta=meta)


# Ratchet in the tool holder (a_RV): holder slot along y; ratchet features (level 5 and 4) and holder features.
RATCHET_RV = np.concatenate([np.stack([np.linspace(0, 0.1, 6), np.zeros(6), np.full(6, 0.02)], 1),
                             np.stack([np.linspace(0, 0.12, 10), np.full(10, 0.01), np.full(10, 0.03)], 1)])
RATCHET_RV_IDS = np.array([[i, -1, -1] for i in range(6)] + [[0, i, -1] for i in range(10)], np.int32)
HOLDER_RV = np.concatenate([np.stack([np.full(6, 0.05), np.linspace(-0.06, 0.06, 6), np.zeros(6)], 1),
                            np.stack([np.full(10, 0.06), np.linspace(-0.06, 0.06, 10), np.full(10, 0.01)], 1)])
HOLDER_RV_IDS = np.array([[20 + i, -1, -1] for i in range(6)] + [[20, i, -1] for i in range(10)], np.int32)
PREGRASP = np.array([0.05, 0.0, 0.08])  # palm relative to the ratchet origin


def holder_demo(slot_y=0.0, holder_xy=(0.0, 0.0), seed=0, noise=0.0005):
    """A two-keyframe a_RV demonstration: reach a pregrasp pose above the ratchet sitting in the holder."""
    rng = np.random.default_rng(seed)
    holder = np.array([0.4, 0.2, 0.0]) + np.concatenate([np.asarray(holder_xy, float), [0.0]])
    ratchet = holder + np.array([0.0, slot_y, 0.0])
    pts = np.concatenate([ratchet[None] + RATCHET_RV, holder[None] + HOLDER_RV])
    ids = np.concatenate([RATCHET_RV_IDS, HOLDER_RV_IDS])
    palm0 = np.array([0.2, -0.2, 0.3])
    palm1 = ratchet + PREGRASP
    obs = [_obs([_cluster(pts, ids, rng, noise, k=32)], p, False, n_clusters=1) for p in (palm0, palm1)]
    return Demonstration("grasp_ratchet", FRAMES, stack_observations(obs), (Step("RV", label="pregrasp"),),
                         meta={"slot_y": slot_y, "seed": seed})


def test_socket_demo_is_consistent():
    demo = socket_demo(r_xy=(0.02, 0.0), r_theta=0.2, b_xy=(0.03, 0.0), noise=0.0)
    after = demo.keyframe(1)
    socket = after.feature_xyz[0, 0]
    bolt_top = after.feature_xyz[0, 6]
    np.testing.assert_allclose(socket - bolt_top, [0, 0, CLEARANCE], atol=1e-9)
