"""The agent step's shortcuts against the plain computations they replace: equal, bit for bit."""

from __future__ import annotations

import dataclasses
import json
import math
import re

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.cluster.hierarchy import fcluster, linkage
from scipy.spatial.distance import pdist

from doraemon_replay.agent.core import Agent, _clean_depth_max
from doraemon_replay.agent.hierarchy import _mean, _mean_rows, flat_clusters
from doraemon_replay.agent.memory import OBJECT_WORDS, ROOM_WORDS, MemoryNode, caption_keywords
from doraemon_replay.agent.retrieval import Query, RetrievalResult, Scored, score
from doraemon_replay.config import Config, preset
from doraemon_replay.numeric import fixedmath
from doraemon_replay.types import Action, CameraIntrinsics, Decision, Observation, Pose
from doraemon_replay.vlm.cache import CachedVlm
from doraemon_replay.vlm.keys import request_key
from doraemon_replay.vlm.knowledge import KnowledgeGraph, Relation, graph_from_answer
from doraemon_replay.vlm.parsing import parse_action, parse_json_object
from doraemon_replay.vlm.record import TokenCounts, VlmRecord
from doraemon_replay.vlm.types import VlmRequest, VlmResponse


def _first_row_numbering(labels):
    first: dict[int, int] = {}
    return [first.setdefault(lab, len(first)) for lab in labels]


# -- the hierarchy's flat clusters ------------------------------------------------------
@settings(max_examples=300, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 5), st.integers(0, 5)), min_size=2, max_size=30),
       st.booleans(), st.floats(0, 8), st.data())
def test_flat_clusters_cut_as_fcluster_does(points, jitter, t, data):
    xy = np.array(points, dtype=float)  # a grid: many equal distances and merge heights
    if jitter:
        xy = xy + np.random.default_rng(len(points)).normal(scale=0.3, size=xy.shape)
    z = linkage(pdist(xy), method="complete")
    # thresholds exactly at merge heights as well as between them
    for cut in (t, float(z[data.draw(st.integers(0, len(z) - 1)), 2]), 0.0, math.inf):
        expected = fcluster(z, t=cut, criterion="distance").tolist()
        assert _first_row_numbering(flat_clusters(z, cut)) == _first_row_numbering(expected)


# -- a clean depth frame's max --------------------------------------------------------
@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf, -0.0, -1e-30, -2.0])
def test_depth_max_shortcut_only_takes_clean_frames(bad):
    depth = np.random.default_rng(0).uniform(0.0, 9.0, (12, 20)).astype(np.float32)
    assert _clean_depth_max(depth) == float(depth.max())
    assert _clean_depth_max(depth[:, ::3]) == float(depth[:, ::3].max())  # a strided view
    assert _clean_depth_max(np.zeros((3, 3), np.float32)) == 0.0
    assert _clean_depth_max(np.zeros((0, 4), np.float32)) is None
    depth[4, 7] = bad
    assert _clean_depth_max(depth) is None


def _frame(rgb: np.ndarray, depth: np.ndarray, step: int = 0) -> Observation:
    h, w = depth.shape
    return Observation(rgb, depth, Pose(0.0, 0.0), CameraIntrinsics(w, h, 1.0, 1.0, w / 2, h / 2),
                       np.eye(4), step, 0)


def _plain_sanitize_flags(depth: np.ndarray) -> list[str]:
    """The checks as written before the shortcut: masks for bad pixels and empty frames."""
    flags = []
    bad = ~np.isfinite(depth) | (depth < 0)
    if np.any(bad):
        flags.append("bad_depth")
        depth = np.where(bad, np.float32(0.0), depth)
    if not np.any(depth > 0):
        flags.append("empty_depth")
    return flags


@settings(max_examples=150, deadline=None)
@given(st.lists(st.sampled_from([0.0, -0.0, 0.5, 3.0, math.nan, math.inf, -math.inf, -1.0,
                                 float(np.finfo(np.float32).max), 1e-45]),
                min_size=6, max_size=6))
def test_sanitize_flags_as_the_masks_give(values):
    depth = np.array(values, dtype=np.float32).reshape(2, 3)
    obs = _frame(np.zeros((2, 3, 3), np.uint8), depth)
    flags: list[str] = []
    out = Agent._sanitize(None, obs, flags)  # type: ignore[arg-type]  # uses no agent state
    assert flags == _plain_sanitize_flags(depth)
    assert out.depth.tobytes() == np.where(~np.isfinite(depth) | (depth < 0), np.float32(0.0),
                                           depth).tobytes()


# -- retrieval scores -----------------------------------------------------------------
def _plain_score(node, node_id, level, q, cfg):
    cos = float(np.clip(fixedmath.dot(node.embedding, q.embedding.astype(np.float64)),
                        -1.0, 1.0))
    sem = (1.0 + cos) / 2.0 if cfg.semantic_form == "normalized" else min(1.0, max(0.0, cos))
    d = math.hypot(node.x - q.x, node.y - q.y)
    spa = math.exp(-d / cfg.spatial_scale) if cfg.spatial_form == "exp" else 1.0 / (1.0 + d)
    task = set(q.keywords)
    key = len(task & set(node.keywords)) / max(len(task), 1)
    if cfg.time_form == "exp":
        tim = math.exp(-max(0.0, q.t_s - node.t_s) / cfg.time_scale)
    else:
        tim = 1.0 / (1.0 + cfg.time_rate * max(0, q.step - node.step))
    total = cfg.w_sem * sem + cfg.w_spa * spa + cfg.w_key * key + cfg.w_time * tim
    return Scored(node_id, level, round(total, 12), round(sem, 12), round(spa, 12),
                  round(key, 12), round(tim, 12))


_WORDS = st.sampled_from(["sofa", "tv", "bed", "kitchen", "plant"])


@settings(max_examples=300, deadline=None)
@given(st.lists(st.floats(-3, 3), min_size=4, max_size=4),
       st.lists(st.floats(-3, 3), min_size=4, max_size=4),
       st.floats(-40, 40), st.floats(-40, 40), st.floats(0, 4000), st.integers(0, 400),
       st.lists(_WORDS, max_size=4), st.lists(_WORDS, max_size=4),
       st.sampled_from(["paper", "authors_code"]))
def test_scores_are_the_plain_formula_exactly(e, qe, x, y, t, step, kw, qkw, name):
    # embeddings not of unit norm too: the cosine then leaves [-1, 1] and is clipped
    node = MemoryNode(0, step, t, x, y, 0.0, "", tuple(kw), np.array(e, np.float32), 0.5)
    q = Query(np.array(qe, np.float32), tuple(qkw), 1.0, -2.0, 4000.0, 400)
    cfg = preset(name).retrieval
    for _ in range(2):  # the second score reuses what the query worked out
        assert score(node, "L3:0", 3, q, cfg) == _plain_score(node, "L3:0", 3, q, cfg)


def test_a_nan_cosine_stays_nan_as_np_clip_leaves_it():
    node = MemoryNode(0, 0, 0.0, 0.0, 0.0, 0.0, "", (), np.array([np.nan, 1], np.float32), 0.5)
    q = Query(np.array([1, 0], np.float32), (), 0.0, 0.0, 0.0, 0)
    got, plain = score(node, "L3:0", 3, q, Config().retrieval), _plain_score(
        node, "L3:0", 3, q, Config().retrieval)
    assert math.isnan(got.sem) and math.isnan(plain.sem) and got.spa == plain.spa


# -- answer parsing -------------------------------------------------------------------
def _plain_parse_json_object(text):
    try:
        strict = json.loads(text)
    except (ValueError, RecursionError):
        strict = None
    if isinstance(strict, dict):
        return strict, "json"
    return parse_json_object(text)  # not a strict object: the embedded search as before


@settings(max_examples=300, deadline=None)
@given(st.sampled_from(["", " ", "\n\t ", "\r\n", "\x0b", "\u00a0", "\ufeff", "x "]),
       st.sampled_from(['{"action": 2}', '{"action": 2, "target_visible": true}', "[1, 2]", "7",
                        '"{"', '{"action": 2} trailing', 'I go {"action": 3}', '{"a": {"b": 1}}',
                        "{oops}", "null"]),
       st.sampled_from(["", " ", "\n", " end"]))
def test_strict_json_is_found_whatever_surrounds_it(before, body, after):
    text = before + body + after
    assert parse_json_object(text) == _plain_parse_json_object(text)
    parsed = parse_action(text, [0, 1, 2, 3])
    strict = _plain_parse_json_object(text)
    if strict[1] == "json" and "action" in strict[0]:
        assert parsed.method == "json" and parsed.value == strict[0]["action"]


# -- the knowledge graph's keywords and summary ---------------------------------------------
def test_graph_keywords_and_summary_are_worked_out_once_and_change_nothing():
    g = graph_from_answer(json.dumps({"target": "Potted_Plant", "attributes": {
        "description": "green", "appearance": ["leafy"], "usual_locations": ["desk", "office"]},
        "related_objects": ["desk", " Shelf "], "rooms": ["office"],
        "relations": [{"subject": "plant", "relation": "on", "object": "desk"}]}), "plant")
    fresh = dataclasses.replace(g)  # the same graph, nothing worked out yet
    assert g.keywords() == ("potted plant", "desk", "shelf", "office")
    assert g.keywords() is g.keywords() and g.summary() is g.summary()
    assert fresh.summary() == g.summary() and fresh.keywords() == g.keywords()
    assert g == dataclasses.replace(g) and g.to_dict() == dataclasses.replace(g).to_dict()
    assert "_keywords" not in json.dumps(g.to_dict())
    other = KnowledgeGraph("tv", relations=(Relation("tv", "on", "wall"),))
    assert other.summary() == "target: tv\ntv on wall" and other.keywords() == ("tv",)


# -- caption keywords ----------------------------------------------------------------------
def _plain_caption_keywords(caption, extra=()):
    text = " " + re.sub(r"[^a-z ]+", " ", caption.lower().replace("_", " ")) + " "
    vocab = dict.fromkeys((*OBJECT_WORDS, *ROOM_WORDS, *extra))
    return tuple(w for w in vocab if w and f" {w} " in text)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.sampled_from([*OBJECT_WORDS[:12], *ROOM_WORDS, "Living_Room", "TV,", "lamp",
                                 "a", "(2.0 m)", ""]), max_size=8),
       st.lists(st.sampled_from(["lamp", "", "sofa", "big lamp"]), max_size=3))
def test_caption_keywords_as_the_plain_scan(words, extra):
    caption = " ".join(words)
    assert caption_keywords(caption, tuple(extra)) == _plain_caption_keywords(caption, tuple(extra))


# -- the response cache's ordinals -------------------------------------------------------------
class _Answers:
    name = "answers"
    source = "standin"

    def generate(self, request: VlmRequest) -> VlmResponse:
        return VlmResponse(text="{}", source="standin", model="m")


def test_repeated_requests_get_the_keys_of_their_ordinals():
    vlm = CachedVlm(_Answers(), mode="record")
    img = np.zeros((2, 2, 3), np.uint8)
    asked = [VlmRequest(role="stop", model="m", prompt=p, images=(img,), step=0)  # type: ignore[arg-type]
             for p in ("a", "b", "a", "a", "b")]
    keys = [vlm.generate(r).key for r in asked]
    assert keys == [request_key(asked[0], 0), request_key(asked[1], 0), request_key(asked[0], 1),
                    request_key(asked[0], 2), request_key(asked[1], 1)]
    vlm.new_episode()
    assert vlm.generate(asked[0]).key == keys[0]


# -- memory lines for ranked nodes -----------------------------------------------------------
def _agent_with_nodes(ids):
    agent = Agent.__new__(Agent)
    agent.config = Config()
    agent.topo = type("Topo", (), {})()
    agent.topo.nodes = [MemoryNode(i, 0, 0.0, float(k), 0.0, 0.0, f"node {i}", (),
                                   np.ones(2, np.float32), 0.5) for k, i in enumerate(ids)]
    return agent


@pytest.mark.parametrize("ids", [[0, 1, 2, 3], [5, 1, 9, 2], [0, 1, 7, 3]])
def test_memory_lines_name_the_ranked_nodes_by_id(ids):
    agent = _agent_with_nodes(ids)
    ranked = [Scored(f"L3:{i}", 3, 0.5, 0.5, 0.5, 0.0, 1.0) for i in (2, 3, 9, 4)]
    obs = _frame(np.zeros((1, 1, 3), np.uint8), np.zeros((1, 1), np.float32), step=3)
    lines = agent._memory_text(RetrievalResult(ranked, [], False), obs)
    expected = [f"node {i} " for i in (2, 3, 9, 4) if i in ids]
    assert [line[: len(e)] for line, e in zip(lines, expected, strict=True)] == expected
    x_of = {i: float(k) for k, i in enumerate(ids)}
    assert all(f"({x_of[i]:.1f} m away" in line
               for line, i in zip(lines, [i for i in (2, 3, 9, 4) if i in ids], strict=True))


# -- a decision as the log holds it ----------------------------------------------------------
_PLAIN = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats(allow_nan=False, allow_infinity=False)
    | st.text(max_size=5),
    lambda inner: st.lists(inner, max_size=3) | st.tuples(inner, inner)
    | st.dictionaries(st.text(max_size=3), inner, max_size=3),
    max_leaves=12)


def _decision(**fields):
    base = dict(step=3, t_ns=5, pose={"x": 0.5, "y": -0.0, "z": 0.0, "yaw": 1e-300},
                action=Action.move(0.5, -0.25), chosen=2,
                candidates=[{"id": 2, "endpoint_px": (3, 4), "r": 0.1}],
                vlm=[VlmRecord(role="exec", model="m", key="k1", prompt="p", answer="a",
                               source="standin", tokens=TokenCounts(input=1, output=1))],
                memory_added={"id": 0, "embedding": [0.25], "keywords": ("tv",)},
                query={"text": "find a tv", "embedding": [0.5]}, rebuild={"nodes": []})
    base.update(fields)
    return Decision(**base)


@settings(max_examples=300, deadline=None)
@given(_PLAIN, _PLAIN)
def test_as_logged_is_the_json_round_trip(stuck, retrieval):
    d = _decision(stuck={"window": stuck}, retrieval={"ranked": retrieval})
    plain = {f.name: getattr(d, f.name) for f in dataclasses.fields(d) if f.name != "rebuild"}
    plain.update(action=d.action.to_dict(), vlm=["k1"], query={"text": "find a tv"},
                 memory_added={"id": 0, "keywords": ("tv",)})
    expected = json.loads(json.dumps(plain, allow_nan=False))
    got = d.as_logged()
    assert got == expected and json.dumps(got) == json.dumps(expected)  # lists, not tuples


def _outcome(fn):
    try:
        return json.dumps(fn())
    except (TypeError, ValueError) as exc:
        return type(exc)


@pytest.mark.parametrize("odd", [np.float64(0.1), np.int64(3), {1: "int key"}, {True: 1},
                                 (np.float32(0.5),), [1, {"a": np.bool_(True)}], {None: 2.5},
                                 [math.nan], {"deep": (math.inf,)}])
def test_as_logged_leaves_other_values_to_json(odd):
    d = _decision(stuck={"odd": odd})
    assert _outcome(lambda: d.as_logged()["stuck"]) == _outcome(
        lambda: json.loads(json.dumps({"odd": odd}, allow_nan=False)))


def test_as_logged_refuses_non_finite_floats_as_json_does():
    with pytest.raises(ValueError, match="not JSON compliant"):
        _decision(stuck={"score": [math.nan]}).as_logged()


# -- the hierarchy's means --------------------------------------------------------------------
@settings(max_examples=300, deadline=None)
@given(st.integers(1, 70), st.integers(1, 12), st.floats(-6, 6), st.integers(0, 2**32 - 1),
       st.sampled_from([np.float32, np.float64, np.float16]))
def test_hierarchy_means_are_numpys_bit_for_bit(n, d, scale, seed, dtype):
    rng = np.random.default_rng(seed)
    with np.errstate(all="ignore"):  # float16 overflows at the larger scales, both ways alike
        rows = (rng.standard_normal((n, d)) * 10.0 ** scale).astype(dtype)
        assert _mean_rows(rows).tobytes() == np.mean(rows, axis=0).tobytes()
        assert _mean_rows(rows).dtype == np.mean(rows, axis=0).dtype
    xy = rng.standard_normal((n, 2)) * 10.0 ** scale
    assert (_mean(xy[:, 0]), _mean(xy[:, 1])) == (float(xy[:, 0].mean()), float(xy[:, 1].mean()))
