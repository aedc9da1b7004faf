"""The ratchet task's demonstrations and ATGs (000 §IV-A, Fig. 8): scripted demonstrators of the five subtasks,
their ATGs, the chain of equivalences and planning across the five (atgjax.studies.ratchet_demos / ratchet_atgs).

One module-scoped recording of the paper's demonstrations (2, 4, 1, 1, 4; 67 x 67 images, the project's default
perception: 8 conv5 features of the untrained seeded AlexNet; C MuJoCo physics) feeds every test.
"""

import dataclasses
import json

import networkx as nx
import numpy as np
import pytest

from atgjax.actions import REF_BODY, REF_END_EFFECTOR
from atgjax.actions.types import KIND_RP, KIND_RV, KIND_VV
from atgjax.graph import shortest_path
from atgjax.graph.device import with_plan_tables
from atgjax.learn.demonstrators import RATCHET_IN_HOLDER_Z_M
from atgjax.learn.tasks import PAPER_DEMOS, RATCHET_SUBTASKS, ratchet_subtask_variations, ratchet_variations, task_spec
from atgjax.sim.sensors import FRAME_INDEX
from atgjax.sim.truth import geom_ids
from atgjax.studies.ratchet_atgs import build_ratchet_atgs, draw_ratchet_atgs, plan_device, plan_host, summarize
from atgjax.sim.ratchet import TIGHTENED_RAD
from atgjax.studies.ratchet_demos import SUBTASK_PREDICATE, ratchet_sim, record_ratchet_task, record_subtask, subtask_script

SIZE = 67
A, B, C, D, E = RATCHET_SUBTASKS
# Fig. 8's structure per subtask: main aspect nodes and the action kinds of its edges, in order.
FIG8 = {A: (4, (KIND_RV, KIND_RP, KIND_RP)), B: (4, (KIND_VV, KIND_VV, KIND_RP)), C: (3, (KIND_RP, KIND_RP)),
        D: (2, (KIND_RP,)), E: (4, (KIND_VV, KIND_VV, KIND_RP))}
RATCHET = ("ratchet_handle", "ratchet_head", "ratchet_socket")
HOLDER = ("holder_base", "holder_post_l", "holder_post_r")
PALM = ("right_palm", "right_forearm")


@pytest.fixture(scope="module")
def ratchet():
    sim = ratchet_sim(width=SIZE, height=SIZE)
    recorded = record_ratchet_task(0, sim=sim)
    return sim, recorded, build_ratchet_atgs(recorded)


def _truth(recorded, task, d, t):
    return recorded[task].demos[d].meta["truth"][t]


def _cluster_geoms(recorded, task, d, t, c) -> set:
    """Geom ids the renderer saw on cluster c's pixels at keyframe t of demonstration d (at least 3 pixels)."""
    demo, seg = recorded[task].demos[d], recorded[task].geom_ids[d, t]
    ids, counts = np.unique(seg[demo.keyframes.cluster_labels[t] == c], return_counts=True)
    return set(ids[counts >= 3].tolist())


def test_subtask_variations_are_seeded_bounded_and_leave_the_grasp_unchanged():
    a, b = ratchet_subtask_variations(B, 3, 4), ratchet_subtask_variations(B, 3, 4)
    for k in a:
        np.testing.assert_array_equal(a[k], b[k])
    other = ratchet_subtask_variations(E, 3, 4)  # another subtask draws another stream
    assert not np.allclose(a["bolt_xy"], other["bolt_xy"])
    assert np.all((a["turn"] >= 1.00) & (a["turn"] <= 1.10)) and np.all(np.linalg.norm(a["bolt_xy"], axis=1) <= 0.02)
    assert np.all((a["mate_yaw"] >= 0.26) & (a["mate_yaw"] <= 0.36))
    assert np.all((a["approach_height"] >= 0.008) & (a["approach_height"] <= 0.012))
    # Subtask (a) keeps the grasp demonstrator's variations (atgjax.learn.demonstrators.record_task).
    from atgjax.learn.tasks import variations

    for k, v in ratchet_variations(5, 2).items():
        np.testing.assert_array_equal(variations(A, 5, 2)[k], v)
    with pytest.raises(ValueError, match="task"):
        ratchet_subtask_variations(A, 0, 1)
    with pytest.raises(ValueError, match="n"):
        ratchet_subtask_variations(B, 0, 0)
    with pytest.raises(ValueError, match="tasks"):
        record_ratchet_task(0, tasks=("juggle",))


def test_rp_destination_rules_on_a_hand_worked_case():
    from atgjax.learn import make_observation
    from atgjax.learn.identify import rp_destination

    # Two clusters of one feature each: cluster 0 at the origin, cluster 1 at x = 0.2 m; tuples (1, -1, -1) and
    # (2, -1, -1). The hand (frame 0) is at x = 0.19 before the action and x = 0.01 after it.
    def obs(hand_x, holding):
        return make_observation(np.array([[[1, -1, -1]], [[2, -1, -1]]]), np.full((2, 1), 5), np.ones((2, 1)),
                                np.array([[[0.0, 0, 0]], [[0.2, 0, 0]]]), np.ones((2, 1), bool),
                                np.array([[hand_x, 0.0, 0.0]]), holding=np.array([holding]))

    before = obs(0.19, True)
    # "hand": still holding after the action -> the cluster nearest the hand after it (0); let go -> the one
    # nearest where the hand was before it (1). "similarity": the cluster sharing the source's tuples (1).
    assert rp_destination(before, obs(0.01, True), 1, 0, "hand") == 0
    assert rp_destination(before, obs(0.01, False), 1, 0, "hand") == 1
    assert rp_destination(before, obs(0.01, True), 1, 0, "similarity") == 1
    with pytest.raises(ValueError, match="rp_rule"):
        rp_destination(before, before, 1, 0, "nearest")


def test_demonstrators_record_the_stated_keyframes_and_action_types(ratchet):
    _, recorded, _ = ratchet
    palm = FRAME_INDEX["right_palm"]
    holding = {A: [False, False, True, True], B: [True] * 3, C: [True] * 3, D: [True] * 2, E: [True, True, False]}
    for task in RATCHET_SUBTASKS:
        spec, demos = task_spec(task), recorded[task].demos
        assert len(demos) == PAPER_DEMOS[task] and recorded[task].geom_ids.shape[:2] == (len(demos), len(holding[task]))
        for demo in demos:
            assert demo.task == task and demo.num_keyframes == len(spec.steps) + 1 == len(holding[task])
            assert demo.steps == spec.steps
            assert demo.keyframes.holding[:, palm].tolist() == holding[task]
            assert demo.keyframes.rgb.shape[1:] == (SIZE, SIZE, 3) and demo.keyframes.cluster_valid.any(axis=1).all()
    kinds = {task: tuple((s.kind, s.reference, s.structural_search) for s in task_spec(task).steps)
             for task in RATCHET_SUBTASKS}
    ee = "end_effector"
    assert kinds[B] == (("VV", ee, False), ("RP", "body", True))  # a_VV, then the mating a_RP with the search
    assert kinds[C] == (("RP", ee, False), ("RP", ee, False))  # two turns relative to the hand frame (type a_2)
    assert kinds[D] == (("RP", ee, False),) and kinds[E] == (("VV", ee, False), ("RP", ee, False))
    # Seeded, small, continuous variation: the demonstrations of a subtask differ.
    for task in (A, B, E):
        v = [d.meta["variation"]["holder_xy"] for d in recorded[task].demos]
        assert not np.allclose(v[0], v[1])


def test_demonstrations_do_what_their_keyframes_say(ratchet):
    sim, recorded, _ = ratchet
    for d in range(PAPER_DEMOS[B]):
        above, mated = _truth(recorded, B, d, 1), _truth(recorded, B, d, 2)
        h = recorded[B].demos[d].meta["variation"]["approach_height"]
        assert above["socket_axis_offset_m"] < 0.002
        assert abs(above["socket_tip"][2] - above["bolt_top"][2] - h) < 0.002
        assert mated["socket_axis_offset_m"] < 0.003 and mated["socket_seat_error_m"] < 0.004
    t0, t1, t2 = (_truth(recorded, C, 0, t) for t in range(3))
    turn = recorded[C].demos[0].meta["variation"]["turn"]
    assert abs(t1["ratchet_yaw"] - t0["ratchet_yaw"] + turn) < 0.03  # clockwise seen from above
    assert abs(t2["ratchet_yaw"] - t0["ratchet_yaw"]) < 0.02  # and back
    for t in (t1, t2):  # the socket stays on the bolt while it turns: the palm circled the socket axis
        assert t["socket_axis_offset_m"] < 0.003 and t["grasp_active"]
        r0 = np.linalg.norm(np.subtract(t0["palm_pos"], t0["bolt_top"])[:2])
        assert abs(np.linalg.norm(np.subtract(t["palm_pos"], t["bolt_top"])[:2]) - r0) < 0.003
    if t0["bolt_angle_rad"] is not None:  # a scene with a bolt hinge (+ = clockwise): the engaged socket turned it,
        assert t1["bolt_angle_rad"] - t0["bolt_angle_rad"] > 0.2  # and the counter-clockwise stroke did not undo it
        assert t2["bolt_angle_rad"] - t0["bolt_angle_rad"] > 0.2
    removed = _truth(recorded, D, 0, 1)
    assert removed["socket_tip"][2] - removed["bolt_top"][2] > 0.03 and removed["grasp_active"]
    ratchet_g, palm_g = set(geom_ids(sim.model, RATCHET).tolist()), set(geom_ids(sim.model, PALM).tolist())
    for d in range(PAPER_DEMOS[E]):
        placed, released = _truth(recorded, E, d, 1), _truth(recorded, E, d, 2)
        rel = np.subtract(placed["ratchet_pos"], placed["holder_pos"])
        assert abs(rel[1]) < 0.003 and abs(rel[2] - RATCHET_IN_HOLDER_Z_M) < 0.004  # in the slot, at rest height
        assert not released["grasp_active"] and abs(released["ratchet_pos"][2] - placed["ratchet_pos"][2]) < 0.005
        seen = set(np.unique(recorded[E].geom_ids[d, 2]).tolist())
        assert seen & ratchet_g and not seen & palm_g  # the hand has left the camera's view


def _assert_subtasks_succeed(status_of, seed):
    """status_of(task, d) -> the truths of demonstration d's keyframes (each with "status", the sim's predicates)."""
    for task in RATCHET_SUBTASKS:
        for d in range(PAPER_DEMOS[task]):
            truths = status_of(task, d)
            end = truths[-1]["status"]
            assert end[SUBTASK_PREDICATE[task]], (seed, task, d, end)
            if task == C:  # the clockwise stroke tightens >= 30°, the anticlockwise one ratchets (within 2°)
                turned, back = (truths[t]["status"]["bolt_angle_rad"] for t in (1, 2))
                assert turned >= TIGHTENED_RAD and abs(back - turned) <= np.radians(2.0), (seed, d, turned, back)
            if task == D:  # removing the socket keeps the tightening
                assert end["tightened"], (seed, d, end)


def test_every_demonstration_ends_its_subtask_by_the_simulator_predicates(ratchet):
    sim, recorded, _ = ratchet
    assert [len(recorded[t].end_status) for t in RATCHET_SUBTASKS] == [PAPER_DEMOS[t] for t in RATCHET_SUBTASKS]
    _assert_subtasks_succeed(lambda task, d: recorded[task].demos[d].meta["truth"], 0)
    # Seed 1: the same scripts in C MuJoCo without perception (the recorded demonstrations run exactly these).
    from atgjax.learn.tasks import variations

    def replay(task, d):
        var = {k: v[d] for k, v in variations(task, 1, PAPER_DEMOS[task]).items()}
        return [truth for _, truth in subtask_script(task)(sim, var)]

    _assert_subtasks_succeed(replay, 1)


def test_each_subtask_starts_where_the_previous_one_ends(ratchet):
    _, recorded, _ = ratchet
    lifted = [_truth(recorded, B, d, 0) for d in range(PAPER_DEMOS[B])]
    assert all(t["grasp_active"] and t["ratchet_pos"][2] - t["holder_pos"][2] > 0.12 for t in lifted)
    start_c = _truth(recorded, C, 0, 0)
    assert start_c["socket_axis_offset_m"] < 0.003 and start_c["socket_seat_error_m"] < 0.004  # mated
    start_d = _truth(recorded, D, 0, 0)
    assert start_d["socket_axis_offset_m"] < 0.003 and start_d["socket_seat_error_m"] < 0.005  # turned back, mated
    for d in range(PAPER_DEMOS[E]):
        t = _truth(recorded, E, d, 0)  # held, the socket lifted off the bolt
        assert t["grasp_active"] and t["socket_axis_offset_m"] < 0.003 and t["socket_tip"][2] - t["bolt_top"][2] > 0.03
    # The start keyframe of subtask k shows the state subtask k - 1 ends in: the same clusters' objects.
    for prev, nxt in zip(RATCHET_SUBTASKS[:-1], RATCHET_SUBTASKS[1:]):
        end = recorded[prev].demos[0].keyframes.holding[-1, FRAME_INDEX["right_palm"]]
        assert all(d.keyframes.holding[0, FRAME_INDEX["right_palm"]] == end for d in recorded[nxt].demos)


def test_each_subtask_atg_has_fig8_structure(ratchet):
    _, recorded, r = ratchet
    for task, (n_main, kinds) in FIG8.items():
        b = r.builds[task]
        main = [i for i, n in enumerate(b.atg.nodes) if not n.background]
        background = [i for i, n in enumerate(b.atg.nodes) if n.background]
        assert len(main) == n_main, task
        assert tuple(e.kind for e in b.atg.edges) == kinds, task
        assert len(background) >= 1 and all(b.atg.nodes[i].atg_id == 1 for i in background), task  # background ATG
        assert not any(e.src in background or e.dst in background for e in b.atg.edges), task
        assert {e.src for e in b.atg.edges} | {e.dst for e in b.atg.edges} == set(main), task
        # The union keeps the subtask's edges under its own ids, named by action and demonstration type.
        for ids, step in zip(r.step_edges[task], task_spec(task).steps):
            for i in ids:
                assert step.label in r.atg.edges[i].name and int(r.atg.edges[i].kind) == {"RV": KIND_RV, "RP": KIND_RP,
                                                                                         "VV": KIND_VV}[step.kind]
        # Distilled where the paper used several demonstrations.
        assert (len(b.aspect_choices) > 0) == (PAPER_DEMOS[task] > 1), task
    for task in (B, E):  # the a_VV: two paired edges from the tool and the target to the interaction node
        e1, e2 = (r.atg.edges[i] for i in r.step_edges[task][0])
        assert e1.pair == r.step_edges[task][0][1] and e1.dst == e2.dst
        assert (e1.src, e2.src) == (r.start_node[task], r.target_node[task])
        assert r.builds[task].selections[0].rule == "lowest_variance" and r.builds[task].selections[0].valid.any()
    mate = r.atg.edges[r.step_edges[B][1][0]].action
    assert int(mate.reference) == REF_BODY and np.asarray(mate.search_cov).trace() > 0  # a_RP + structural search
    for task, s in ((C, 0), (C, 1), (D, 0), (E, 1)):
        act = r.atg.edges[r.step_edges[task][s][0]].action
        assert int(act.reference) == REF_END_EFFECTOR and not np.asarray(act.search_cov).any()
    lift = np.asarray(r.atg.edges[r.step_edges[D][0][0]].action.offset_pos[0])
    # removal: straight up in the hand frame (within 6°: the mating's press leaves the palm ~5 mm off its target
    # along the handle, and the measured start pose carries it into the learned offset)
    assert lift[2] > 0.06 and np.linalg.norm(lift[:2]) < 0.1 * lift[2]


def test_aspect_nodes_show_the_objects_fig8_names(ratchet):
    sim, recorded, r = ratchet
    ratchet_g, holder_g, palm_g = (set(geom_ids(sim.model, n).tolist()) for n in (RATCHET, HOLDER, PALM))
    bolt_g = set(geom_ids(sim.model, ("bolt_plate",)).tolist())

    def shows(task, node):
        t, c = {v: k for k, v in r.builds[task].node_of.items()}[node - r.offsets[task]]
        return _cluster_geoms(recorded, task, 0, t, c)

    start_a = shows(A, r.holder_node)
    assert start_a & ratchet_g and start_a & holder_g and not start_a & palm_g  # ratchet in holder, no hand
    tool_b = shows(B, r.start_node[B])
    assert tool_b & ratchet_g and tool_b & palm_g
    assert shows(B, r.target_node[B]) & bolt_g and not shows(B, r.target_node[B]) & ratchet_g
    assert shows(E, r.target_node[E]) & holder_g and not shows(E, r.target_node[E]) & ratchet_g
    end_e = shows(E, r.goal_node)
    assert end_e & ratchet_g and end_e & holder_g and not end_e & palm_g  # back in the holder, hand gone
    # In every demonstration each step's destination cluster shows the ratchet (the pregrasp: the hand above it).
    from atgjax.learn.identify import identify_step

    for task in RATCHET_SUBTASKS:
        for d, demo in enumerate(recorded[task].demos):
            for t in range(len(demo.steps)):
                dst = _cluster_geoms(recorded, task, d, t + 1, identify_step(demo, t, "hand").dst)
                assert dst & (palm_g if (task, t) == (A, 0) else ratchet_g), (task, d, t)


def test_tightening_turns_are_hand_frame_arcs_about_the_socket_axis(ratchet):
    _, recorded, r = ratchet
    demo = recorded[C].demos[0]
    palm = FRAME_INDEX["right_palm"]
    for s, sign in ((0, -1.0), (1, 1.0)):
        act = r.atg.edges[r.step_edges[C][s][0]].action
        before = demo.meta["truth"][s]
        rot = demo.keyframes.frame_rot[s, palm].astype(np.float64)
        theta = sign * demo.meta["variation"]["turn"]
        # Expected a_RP: the palm turns by theta about the socket axis; in the hand frame its offset is
        # (I - Rz(theta)) s, s = socket axis relative to the palm in the hand frame (about 0.13 m along the handle).
        sock = rot.T @ (np.subtract(before["bolt_top"], demo.keyframes.frame_pos[s, palm]))
        sock[2] = 0.0
        rz = np.array([[np.cos(theta), -np.sin(theta), 0], [np.sin(theta), np.cos(theta), 0], [0, 0, 1]])
        np.testing.assert_allclose(np.asarray(act.offset_pos[0]), (np.eye(3) - rz) @ sock, atol=0.004)
        assert 0.11 < np.linalg.norm(sock) < 0.14
        q = np.asarray(act.offset_quat[0], np.float64)
        q = -q if q[0] < 0 else q
        assert abs(2 * np.arctan2(q[3], q[0]) - theta) < 0.03 and np.linalg.norm(q[1:3]) < 0.02  # a yaw of theta


def test_cross_atg_plan_visits_the_five_subtasks_in_order(ratchet):
    _, _, r = ratchet
    g = r.atg
    assert sorted(g.equivalences) == sorted((min(a, b), max(a, b)) for a, b in r.chain) and len(r.chain) == 4
    assert r.goal_node not in g.equivalent_to(r.holder_node)  # else the goal is reached by no action
    expected_subtasks = [A] * 3 + [B] * 2 + [C] * 2 + [D] + [E] * 2
    expected_kinds = [KIND_RV, KIND_RP, KIND_RP, KIND_VV, KIND_RP, KIND_RP, KIND_RP, KIND_RP, KIND_VV, KIND_RP]
    host = plan_host(r)
    assert [r.subtask_of_edge(e) for e in host] == expected_subtasks
    assert [g.edges[e].kind for e in host] == expected_kinds
    assert g.edges[host[0]].src == r.holder_node and g.edges[host[-1]].dst == r.goal_node
    # networkx on the same graph (equivalences as zero-cost links): the same action edges.
    nxg = g.to_networkx()
    nodes = nx.shortest_path(nxg, r.holder_node, r.goal_node, weight="cost")
    via_nx = []
    for u, v in zip(nodes[:-1], nodes[1:]):
        links = {k: a for k, a in nxg[u][v].items() if a["kind"] != "equivalent"}
        if links:
            via_nx.append(min(links, key=lambda k: (links[k]["cost"], k)))
    assert via_nx == host
    # The jitted planner (reverse Bellman-Ford + next-edge walk), scatter sweeps and fused table sweeps.
    for datg in (g.freeze(), with_plan_tables(g.freeze())):
        edges = plan_device(datg, r.holder_node, r.goal_node)
        assert [int(e) for e in edges if e >= 0] == host and np.all(edges[len(host):] == -1)
    # Without the chain's equivalences the subtasks do not connect.
    unchained = g.copy()
    unchained.equivalences = []
    assert shortest_path(unchained, r.holder_node, r.goal_node) is None


def test_same_seed_same_demonstrations(ratchet):
    sim, recorded, _ = ratchet
    again = record_subtask(D, 0, sim=sim)
    (a,), (b,) = recorded[D].demos, again.demos
    for f in dataclasses.fields(a.keyframes):
        x, y = getattr(a.keyframes, f.name), getattr(b.keyframes, f.name)
        assert (x is None) == (y is None), f.name
        if x is not None:
            np.testing.assert_array_equal(x, y, err_msg=f.name)
    assert a.meta == b.meta and a.steps == b.steps
    np.testing.assert_array_equal(recorded[D].geom_ids, again.geom_ids)
    other = record_subtask(D, 1, sim=sim)
    assert other.demos[0].meta["variation"] != a.meta["variation"]


def test_summary_and_fig8_drawing(ratchet, tmp_path):
    _, _, r = ratchet
    s = json.loads(json.dumps(summarize(r)))  # JSON-able
    for task, (n_main, kinds) in FIG8.items():
        assert s["subtasks"][task]["main_nodes"] == n_main and s["subtasks"][task]["edges"] == len(kinds)
    assert [p["subtask"] for p in s["plan"]] == [A] * 3 + [B] * 2 + [C] * 2 + [D] + [E] * 2
    turn = s["subtasks"][C]["steps"]
    assert turn[0]["rotation_deg"] < -20 and turn[1]["rotation_deg"] > 20  # clockwise, then counter-clockwise
    assert all(n.thumbnail is not None and n.thumbnail.ndim == 3 for n in r.atg.nodes)
    path = draw_ratchet_atgs(r, tmp_path / "fig8.png")
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000
    import matplotlib.image

    img = matplotlib.image.imread(path)
    assert img.shape[0] > 500 and img.shape[1] > 500
    assert not list(tmp_path.glob(".*.tmp"))  # written atomically: no temporary file left


@pytest.mark.slow
def test_oracle_features_give_the_same_structure_and_plan():
    sim = ratchet_sim(width=SIZE, height=SIZE, features="oracle")
    recorded = record_ratchet_task(0, {B: 2, E: 2}, sim=sim)
    assert all(d.meta["perception"]["features"] == "oracle" for rec in recorded.values() for d in rec.demos)
    assert recorded[A].demos[0].keyframes.cluster_valid.shape[1] == 3  # one cluster per body: ratchet, bolt, holder
    r = build_ratchet_atgs(recorded)
    for task, (n_main, kinds) in FIG8.items():
        b = r.builds[task]
        assert sum(not n.background for n in b.atg.nodes) == n_main and tuple(e.kind for e in b.atg.edges) == kinds
    # The oracle's tool cluster is the ratchet (features 0..7), its targets the bolt platform and the holder.
    first = lambda node: int(np.asarray(r.atg.nodes[node].aspect.ids)[0, 0])  # noqa: E731
    assert first(r.holder_node) < 100 and first(r.start_node[B]) < 100
    assert 100 <= first(r.target_node[B]) < 200 and 200 <= first(r.target_node[E]) < 300
    assert [r.subtask_of_edge(e) for e in plan_host(r)] == [A] * 3 + [B] * 2 + [C] * 2 + [D] + [E] * 2
