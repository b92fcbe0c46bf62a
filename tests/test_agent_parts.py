"""Agent components against hand-computed cases and invariants."""

from __future__ import annotations

import itertools
import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from doraemon_replay.agent.ensurance import StuckDetector, choose_escape
from doraemon_replay.agent.exploration import ExplorationMap
from doraemon_replay.agent.hierarchy import MAX_LINKAGE_NODES, HierarchyCache, build_hierarchy
from doraemon_replay.agent.memory import MemoryNode, TopologicalMap, caption_keywords
from doraemon_replay.agent.proposer import ActionProposer, ground_points
from doraemon_replay.agent.retrieval import Query, retrieve, score
from doraemon_replay.config import Config, apply_overrides, preset
from doraemon_replay.types import CameraIntrinsics, Observation, Pose


def unit(v):
    v = np.asarray(v, dtype=np.float32)
    return v / np.linalg.norm(v)


def node(i, x, y, emb, *, kw=(), t=0.0, step=0, caption=""):
    return MemoryNode(i, step, t, x, y, 0.0, caption, tuple(kw), unit(emb), 0.5)


# -- stuck detection -------------------------------------------------------------------
def test_stuck_flags_staying_still_at_the_first_kth_window():
    cfg = Config().stuck  # window 10, k 3, threshold 6
    det = StuckDetector(cfg)
    flags = [det.update(Pose(1.0, 1.0, 0.0, 0.0), node_added=False).flag for _ in range(15)]
    # windows exist from the 10th pose on (index 9); the third such window is index 11
    assert flags.index(True) == 11 and not any(flags[:11])
    assert det.last.score == 7.0 and det.last.eta == 0.0 and det.last.rho == 0.0


def test_stuck_flags_spinning_with_infinite_rho():
    det = StuckDetector(Config().stuck)
    states = [det.update(Pose(0.0, 0.0, 0.0, 0.5 * i), node_added=False) for i in range(12)]
    assert states[-1].flag and states[-1].rho is None and states[-1].rho_infinite
    assert states[-1].score == 10.0


def test_walking_is_not_stuck_and_code_rule_moves_on_nodes():
    det = StuckDetector(Config().stuck)
    assert not any(det.update(Pose(0.8 * i, 0.0), node_added=False).flag for i in range(30))
    code = StuckDetector(preset("authors_code").stuck)
    for _ in range(30):  # no memory node added: the code's rule does not advance
        assert code.update(Pose(0.0, 0.0), node_added=False).score is None
    flags = [code.update(Pose(0.0, 0.0), node_added=True).flag for _ in range(14)]
    assert flags.index(True) == 13  # 10 poses for a window, mean of 5 windows (7 > 6)


def test_escape_kinds_are_chosen_from_context():
    from doraemon_replay.agent.proposer import Candidate

    cfg = Config().escape
    rng = np.random.default_rng(0)
    thetas = np.linspace(-1, 1, 11)
    corner = choose_escape([], thetas, np.full(11, 0.3), Pose(0, 0), [], rng, cfg)
    assert corner.kind == "corner" and corner.action.r == 0.0
    arrows = [Candidate(1, 1.0, 0.1, 1.5, (1, 0), None, False)]
    narrow = choose_escape(arrows, thetas, np.full(11, 1.5), Pose(0, 0), [], rng, cfg)
    assert narrow.kind == "narrow" and narrow.action.r == cfg.backward_step and narrow.draw is not None
    wide = [Candidate(i, 1.0, t, 1.5, (1, 0), None, False) for i, t in enumerate((-0.8, 0.0, 0.8), 1)]
    amb = choose_escape(wide, thetas, np.full(11, 1.5), Pose(0, 0, 0, 0.0), [(0, 0), (1, 0)], rng, cfg)
    assert amb.kind == "ambiguous" and abs(abs(amb.action.theta) - math.pi / 2) < 1e-9


# -- memory, hierarchy, retrieval -------------------------------------------------------
def test_topological_map_schedule_and_edges():
    topo = TopologicalMap(Config().memory)
    assert topo.should_add(0, 0, 0)
    topo.add(node(0, 0.0, 0.0, [1, 0]))
    assert not topo.should_add(2, 0.3, 0.0) and topo.should_add(3, 0.0, 0.0)
    assert topo.should_add(1, 0.6, 0.0)  # moved more than 0.5 m
    topo.add(node(1, 0.9, 0.0, [1, 0], step=3))
    topo.add(node(2, 5.0, 0.0, [1, 0], step=6))
    assert topo.edges() == [(0, 1), (1, 2)]  # 1 is near 0; 2 links only to its predecessor


def test_clustering_points_in_two_rooms():
    rng = np.random.default_rng(3)
    nodes = []
    for i in range(12):  # a kitchen around (0, 0) and a bedroom around (8, 0)
        room = i % 2
        nodes.append(node(i, 8.0 * room + rng.uniform(-0.8, 0.8), rng.uniform(-0.8, 0.8),
                          [1, 0.1 * rng.random(), 0] if room == 0 else [0, 0.1 * rng.random(), 1],
                          kw=("counter", "kitchen") if room == 0 else ("bed", "bedroom"), step=i))
    h = build_hierarchy(nodes, Config().memory, step=12)
    rooms = [n for n in h.nodes.values() if n.level == 1]
    assert sorted(r.label for r in rooms) == ["bedroom", "kitchen"]
    for r in rooms:
        members = {int(c.split(":")[1]) for a in r.children for c in h.nodes[a].children}
        assert len({m % 2 for m in members}) == 1  # each room holds one side only
        assert len(r.hull) >= 3
    root = h.nodes[h.root]
    assert root.level == 0 and abs(float(np.linalg.norm(root.embedding)) - 1) < 1e-5
    assert h.to_dict() == build_hierarchy(nodes, Config().memory, step=12).to_dict()


def test_retrieval_score_of_a_known_node_by_hand():
    cfg = Config().retrieval  # paper: 0.45 / 0.30 / 0.20 / 0.05
    n = node(0, 3.0, 4.0, [1, 0], kw=("sofa", "living room"), t=100.0, step=2)
    q = Query(unit([1, 0]), ("sofa", "tv", "plant", "living room"), 0.0, 0.0, 700.0, 10)
    s = score(n, "L3:0", 3, q, cfg)
    expected = 0.45 * 1.0 + 0.30 * math.exp(-5 / 5) + 0.20 * 2 / 4 + 0.05 * math.exp(-600 / 600)
    assert s.score == pytest.approx(expected, abs=1e-12)
    code = preset("authors_code").retrieval
    s2 = score(n, "L3:0", 3, q, code)
    assert s2.score == pytest.approx(0.35 * 1 + 0.30 / 6 + 0.20 * 0.5 + 0.15 / (1 + 0.8), abs=1e-12)


@pytest.mark.parametrize("term", ["sem", "spa", "key", "time"])
def test_each_term_changes_a_ranking(term):
    cfg = Config().retrieval
    a = node(0, 1.0, 0.0, [1, 0], kw=("sofa",), t=10.0, step=1)
    b = node(1, 1.0, 0.0, [1, 0], kw=("sofa",), t=10.0, step=1)
    if term == "sem":
        b.embedding = unit([0.2, 1])
    elif term == "spa":
        b.x = 9.0
    elif term == "key":
        b.keywords = ()
    else:
        b.t_s, b.step = -2000.0, -30
    q = Query(unit([1, 0]), ("sofa",), 0.0, 0.0, 20.0, 3)
    res = retrieve(None, [b, a], q, cfg)
    assert [s.id for s in res.ranked] == ["L3:0", "L3:1"]
    assert getattr(res.ranked[0], term) > getattr(res.ranked[1], term)


def test_beam_search_over_a_hierarchy_and_failure():
    nodes = [node(i, float(i), 0.0, [1, 0.1 * i], kw=("chair",), step=i) for i in range(30)]
    h = build_hierarchy(nodes[:25], Config().memory, step=25)
    q = Query(unit([1, 0]), ("chair",), 0.0, 0.0, 0.0, 30)
    res = retrieve(h, nodes, q, Config().retrieval)
    assert len(res.ranked) == 8 and not res.failed
    assert res.ranked == sorted(res.ranked, key=lambda s: (-s.score, s.level, s.id))
    assert len(res.expanded) == 2 and all(len(lvl) <= 5 for lvl in res.expanded)
    strict = apply_overrides(Config(), ["retrieval.failure_threshold=0.99"]).retrieval
    assert not retrieve(h, nodes, q, strict).failed  # node 0 matches perfectly: score 1.0
    far = Query(unit([0, 1]), ("bed",), 100.0, 0.0, 0.0, 30)
    assert retrieve(h, nodes, far, strict).failed


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(-1, 1), min_size=3, max_size=3), st.floats(-50, 50), st.floats(-50, 50),
       st.floats(0, 5000), st.integers(0, 500), st.sampled_from(["paper", "authors_code"]))
def test_scores_stay_in_unit_interval(e, x, y, t, step, name):
    if np.linalg.norm(e) < 1e-3:
        e = [1.0, 0.0, 0.0]
    n = node(0, x, y, e, kw=("sofa",), t=t, step=step)
    q = Query(unit([0, 0, 1]), ("sofa", "tv"), 0.0, 0.0, 5000.0, 500)
    s = score(n, "L3:0", 3, q, preset(name).retrieval)
    for v in (s.score, s.sem, s.spa, s.key, s.time):
        assert -1e-12 <= v <= 1 + 1e-12


def test_big_rebuilds_are_bounded_by_tiles():
    rng = np.random.default_rng(0)
    n = MAX_LINKAGE_NODES + 200
    nodes = [node(i, float(rng.uniform(0, 40)), float(rng.uniform(0, 40)),
                  rng.normal(size=8), step=i) for i in range(n)]
    h = build_hierarchy(nodes, Config().memory, step=n)
    leaves = [c for a in h.nodes.values() if a.level == 2 for c in a.children]
    assert len(leaves) == n and len(set(leaves)) == n


def _tree(h):
    return json.dumps(h.to_dict()), [h.nodes[k].embedding.tobytes() for k in sorted(h.nodes)]


@pytest.mark.parametrize("sizes", [range(1, 40), range(MAX_LINKAGE_NODES - 4, MAX_LINKAGE_NODES + 60, 7)])
def test_a_rebuild_with_the_cache_is_the_same_tree(sizes):
    rng = np.random.default_rng(5)
    n = max(sizes)
    side = 40.0 if n > MAX_LINKAGE_NODES else 6.0
    nodes = [node(i, float(rng.uniform(0, side)), float(rng.uniform(0, side)),
                  rng.normal(size=8), kw=("bed",) if i % 3 else ("sofa", "kitchen"), step=i)
             for i in range(n)]
    cache = HierarchyCache()
    for k in sizes:
        cached = build_hierarchy(nodes[:k], Config().memory, step=k, cache=cache)
        assert _tree(cached) == _tree(build_hierarchy(nodes[:k], Config().memory, step=k))


def test_caption_keywords():
    assert caption_keywords("I see a sofa (2.0 m), a tv monitor. This looks like a living room.") \
        == ("monitor", "sofa", "tv", "tv monitor", "living room")


# -- proposer ---------------------------------------------------------------------------
def _camera(width=160, height=90):
    intr = CameraIntrinsics.from_hfov(width, height, 131.0)
    pitch = -0.45
    fwd = np.array([math.cos(pitch), 0.0, math.sin(pitch)])
    right = np.array([0.0, -1.0, 0.0])
    down = np.cross(fwd, right)
    t = np.eye(4)
    t[:3, :3] = np.stack([right, down, fwd], axis=1)
    t[:3, 3] = [0.0, 0.0, 1.5]
    return intr, t


def floor_depth(intr, t):
    """z-depth of the floor plane for every pixel (0 where a ray misses it)."""
    v, u = np.mgrid[0:intr.height, 0:intr.width].astype(np.float64)
    rays = np.stack([(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy, np.ones_like(u)], -1)
    world_z = rays @ t[:3, :3].T[:, 2]
    depth = np.where(world_z < -1e-6, -1.5 / np.minimum(world_z, -1e-6), 0.0)
    return np.minimum(depth, 20.0).astype(np.float32)


def _obs(depth, intr, t, step=0):
    return Observation(rgb=np.zeros((*depth.shape, 3), np.uint8), depth=depth, pose=Pose(0, 0),
                       intrinsics=intr, t_world_camera=t, step=step, t_ns=0)


def _proposer(cfg=None):
    cfg = cfg or Config()
    return ActionProposer(cfg.proposer, cfg.sim, ExplorationMap((0.0, 0.0)))


def test_open_floor_gives_long_spaced_arrows_and_action_zero():
    intr, t = _camera()
    cands, _ = _proposer().propose(_obs(floor_depth(intr, t), intr, t))
    assert cands[0].id == 0 and cands[0].kind == "turn_around"
    arrows = [c for c in cands if c.kind == "arrow"]
    assert len(arrows) >= 3 and all(c.r == 1.7 for c in arrows)
    thetas = [c.theta for c in arrows]
    assert thetas == sorted(thetas, reverse=True)  # numbered left to right
    assert min(abs(a - b) for a, b in itertools.pairwise(thetas)) >= math.radians(20) - 1e-6
    assert [c.id for c in cands] == list(range(len(cands)))


def test_turn_around_cooldown_and_defaults_when_nothing_is_viable():
    intr, t = _camera()
    p = _proposer()
    cands, _ = p.propose(_obs(floor_depth(intr, t), intr, t, step=0))
    p.note_action(0, cands[0])
    later, _ = p.propose(_obs(floor_depth(intr, t), intr, t, step=2))
    assert later[0].id == 1  # action 0 is cooling down
    wall = np.full((intr.height, intr.width), 0.4, np.float32)  # a wall 0.4 m away fills the view
    none, cloud = _proposer().propose(_obs(wall, intr, t))
    assert len(cloud.floor) == 0
    assert [c.kind for c in none] == ["turn_around", "rotate", "rotate"]
    assert all(c.r == 0.0 for c in none)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 150), st.integers(20, 80), st.integers(4, 60),
                          st.integers(4, 40), st.floats(0.3, 4.0)), max_size=5))
def test_no_candidate_arrow_crosses_an_obstacle_in_the_depth_image(blocks):
    intr, t = _camera()
    depth = floor_depth(intr, t)
    for u0, v0, w, h, d in blocks:  # closer surfaces: obstacles standing on the floor
        patch = depth[v0:v0 + h, u0:u0 + w]
        depth[v0:v0 + h, u0:u0 + w] = np.minimum(patch, np.float32(d))
    obs = _obs(depth, intr, t)
    cfg = Config()
    cands, _ = _proposer(cfg).propose(obs)
    cloud = ground_points(obs, cfg.sim, cfg.proposer.navigable_height_tol)
    radius = cfg.sim.agent_radius
    for c in cands:
        if c.kind != "arrow":
            continue
        d = np.array([math.cos(c.theta), math.sin(c.theta)])
        if len(cloud.obstacles):
            along = cloud.obstacles @ d
            perp = np.abs(cloud.obstacles[:, 0] * d[1] - cloud.obstacles[:, 1] * d[0])
            inside = (perp < radius) & (along > -radius) & (along < c.r + radius)
            assert not np.any(inside), c
