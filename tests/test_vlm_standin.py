"""The stand-in VLM: it answers from the request alone (prompt, images, perception), each Exec
stage driven by its prompt section, with a seeded error model that replay reproduces."""

from __future__ import annotations

import json
import math
import pickle
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from doraemon_replay.config import Config, apply_overrides
from doraemon_replay.sim.follower import ShortestPathFollower
from doraemon_replay.types import Action, wrap_angle
from doraemon_replay.vlm.cache import CachedVlm
from doraemon_replay.vlm.knowledge import graph_from_answer
from doraemon_replay.vlm.parsing import parse_action, parse_done
from doraemon_replay.vlm.perception import colour_name, perceive, with_arrows
from doraemon_replay.vlm.prompts import caption_prompt, decompose_prompt, exec_prompt, stop_prompt
from doraemon_replay.vlm.standin import StandinVlm, parse_prompt, standin_model
from doraemon_replay.vlm.types import VlmRequest
from doraemon_replay.world.parts import DOOR_ID_BASE, detector_labels

ROOT = Path(__file__).resolve().parents[1]


def _cands(n: int = 4):
    out = [{"id": 0, "r": 0.0, "theta": math.pi, "explored": False}]
    for i, deg in enumerate(np.linspace(50, -50, n), start=1):
        out.append({"id": i, "r": 1.2, "theta": math.radians(float(deg)), "explored": False})
    return out


def _perception(objects, arrows=((1, (60, 80)), (2, (120, 80)), (3, (200, 80)), (4, (280, 80)))):
    return with_arrows({"width": 320, "height": 180, "objects": objects}, list(arrows))


def _obj(cat, u, pixels=900, near=2.0, oid=7, color="red"):
    return {"id": oid, "category": cat, "color": color, "pixels": pixels,
            "centroid_px": [float(u), 90.0], "near_depth_m": near}


def _exec(vlm, prompt, perception):
    req = VlmRequest(role="exec", model=vlm.model, prompt=prompt, images=(np.zeros((2, 2, 3),
                     np.uint8),), perception=(perception,))
    text = vlm.generate(req).text
    return parse_action(text, [c["id"] for c in _cands()]).value, text


GRAPH = "target: chair\nusually in: dining room, office\noften near: table, desk"


def test_target_in_view_picks_the_arrow_whose_label_is_nearest():
    vlm = StandinVlm()
    prompt = exec_prompt("chair", _cands(), [], GRAPH)
    chosen, text = _exec(vlm, prompt, _perception([_obj("chair", 205)]))
    assert chosen == 3 and '"target_visible": true' in text


def test_memory_section_steers_toward_the_entry_bearing_and_without_it_the_reason_is_gone():
    vlm = StandinVlm()
    # A memory that names the target, 3 m away at -45 deg (right): arrow 4 is at -50 deg.
    memory = ["I see a red chair ahead (1.0 m). (3.0 m away, bearing -45 deg, 6 steps ago, "
              "relevance 0.71)"]
    seen = [_obj("bed", 160)]  # a bedroom: without memory, stage 4 would turn around
    with_memory, text = _exec(vlm, exec_prompt("chair", _cands(), memory, GRAPH), _perception(seen))
    assert with_memory == 4 and "Memory" in text
    without, _ = _exec(vlm, exec_prompt("chair", _cands(), [], GRAPH), _perception(seen))
    assert without != with_memory
    # Behind the agent: turn around.
    behind = ["a red chair (2.0 m away, bearing 170 deg, 3 steps ago, relevance 0.6)"]
    assert _exec(vlm, exec_prompt("chair", _cands(), behind, GRAPH), _perception([]))[0] == 0


def test_related_object_from_the_graph_and_unlikely_room_stages():
    vlm = StandinVlm()
    table = [_obj("table", 60, oid=3)]
    chosen, text = _exec(vlm, exec_prompt("chair", _cands(), [], GRAPH), _perception(table))
    assert chosen == 1 and "often near" in text
    # The same frame without the graph's related objects (CoDe-VLM off): no reason to go there.
    bare, _ = _exec(vlm, exec_prompt("chair", _cands(), [], "target: chair"), _perception(table))
    assert bare != 1 or "often near" not in _
    # A bathroom while looking for a chair: the doorway in view, else turn around.
    bath = [_obj("toilet", 160, oid=4), _obj("doorway", 282, oid=DOOR_ID_BASE, color="brown")]
    assert _exec(vlm, exec_prompt("chair", _cands(), [], GRAPH), _perception(bath))[0] == 4
    assert _exec(vlm, exec_prompt("chair", _cands(), [], GRAPH), _perception(bath[:1]))[0] == 0
    # Nothing known: explore (unexplored, longer arrows).
    cands = _cands()
    cands[1]["explored"] = True
    assert _exec(vlm, exec_prompt("chair", cands, [], GRAPH), _perception([]))[0] == 2


def test_topk_changes_the_exec_prompt_and_the_parser_reads_every_memory_line():
    lines = [f"a table ({1 + i}.0 m away, bearing {10 * i} deg, {i} steps ago, relevance 0.5)"
             for i in range(12)]
    p4 = exec_prompt("chair", _cands(), lines[:4], GRAPH)
    p12 = exec_prompt("chair", _cands(), lines, GRAPH)
    assert p4 != p12
    assert len(parse_prompt(p12).memory) == 12 and len(parse_prompt(p4).memory) == 4
    assert parse_prompt(p12).related == ("table", "desk")


def test_stop_vote_needs_the_target_close_by_its_own_depth():
    vlm = StandinVlm()

    def vote(objs):
        return parse_done(vlm.generate(VlmRequest(role="stop", model=vlm.model,
                                                  prompt=stop_prompt("bed"),
                                                  perception=(_perception(objs),))).text).value

    assert vote([_obj("bed", 160, near=0.8)]) == 1
    assert vote([_obj("bed", 160, near=2.5)]) == 0
    assert vote([_obj("sofa", 160, near=0.5)]) == 0


def test_without_perception_it_says_it_cannot_see():
    vlm = StandinVlm()
    cap = vlm.generate(VlmRequest(role="caption", model=vlm.model, prompt=caption_prompt(),
                                  perception=(None,))).text
    assert "cannot" in cap
    stop = vlm.generate(VlmRequest(role="stop", model=vlm.model, prompt=stop_prompt("bed"),
                                   perception=(None,))).text
    assert parse_done(stop).value == 0


def test_model_string_names_version_and_profile():
    assert standin_model(Config().vlm) == "standin-1:perfect"
    noisy = apply_overrides(Config(), ["vlm.standin.profile=noisy"])
    assert standin_model(noisy.vlm) == "standin-1:noisy"


def test_noisy_profile_injects_every_error_kind_and_lists_them():
    cfg = apply_overrides(Config(), ["vlm.standin.profile=noisy"])
    vlm = CachedVlm(StandinVlm(cfg.vlm), mode="record")
    kinds: set[str] = set()
    seen = [_obj("chair", 200, pixels=120), _obj("sofa", 90, pixels=3000, oid=8)]
    for i in range(300):
        for role, prompt in (("exec", exec_prompt(f"chair {i}", _cands(), [], GRAPH)),
                             ("stop", stop_prompt(f"chair {i}"))):
            vlm.generate(VlmRequest(role=role, model=vlm.backend.model, prompt=prompt,  # type: ignore[union-attr]
                                    perception=(_perception(seen),)))
    for r in vlm.cache.records():
        assert isinstance(r.injected, list)
        kinds.update(e.kind for e in r.injected)
    assert kinds == {"missed_detection", "confusion", "false_stop", "wrong_arrow", "malformed"}
    perfect = CachedVlm(StandinVlm(), mode="record")
    perfect.generate(VlmRequest(role="exec", model="m", prompt=exec_prompt("chair", _cands(), [],
                                GRAPH), perception=(_perception(seen),)))
    assert perfect.cache.records()[0].injected == []


def test_same_request_same_answer_and_the_draws_follow_the_key():
    cfg = apply_overrides(Config(), ["vlm.standin.profile=noisy"])
    req = VlmRequest(role="exec", model="m", prompt=exec_prompt("chair", _cands(), [], GRAPH),
                     perception=(_perception([_obj("chair", 200, pixels=150)]),))
    answers = {StandinVlm(cfg.vlm).generate(req).text for _ in range(5)}
    assert len(answers) == 1


def test_perception_is_vectorised_and_matches_a_per_object_scan():
    rng = np.random.default_rng(0)
    seg = rng.integers(0, 6, size=(90, 160)).astype(np.int32)
    seg[10:40, 20:60] = 9
    depth = rng.uniform(0.5, 4.0, size=seg.shape).astype(np.float32)
    depth[0, :] = 0.0
    rgb = np.zeros((90, 160, 3), np.uint8)
    rgb[seg == 9] = (200, 30, 30)
    labels = {i: f"c{i}" for i in range(1, 10)}
    per = perceive(rgb, depth, seg, labels)
    assert per is not None
    by_id = {o["id"]: o for o in per["objects"]}
    for oid, obj in by_id.items():
        v, u = np.nonzero(seg == oid)
        assert obj["pixels"] == len(v)
        assert obj["centroid_px"] == [round(float(u.mean()), 1), round(float(v.mean()), 1)]
        d = np.sort(depth[v, u][depth[v, u] > 0].astype(np.float64))
        assert obj["near_depth_m"] == round(float(d[int(0.1 * (len(d) - 1))]), 3)
    assert by_id[9]["color"] == "red"
    assert perceive(rgb, depth, None, labels) is None


def test_colour_names():
    assert colour_name((220, 30, 30)) == "red"
    assert colour_name((30, 60, 200)) == "blue"
    assert colour_name((240, 240, 240)) == "white"
    assert colour_name((20, 20, 20)) == "black"
    assert colour_name((110, 70, 40)) == "brown"


def test_every_role_from_real_frames_and_doorways_are_seen(env3):
    labels = detector_labels(env3.spec)
    assert sum(1 for v in labels.values() if v == "doorway") == len(env3.spec.doors)
    vlm = CachedVlm(StandinVlm(), mode="record")
    obs, info = env3.reset(seed=0)
    target = info["episode"].task.category
    per = perceive(obs.rgb, obs.depth, obs.segmentation, labels)
    def ask(role, prompt):  # reads the current frame's perception
        return vlm.generate(VlmRequest(role=role, model="m", prompt=prompt, images=(obs.rgb,),
                                       perception=(per,))).text
    graph = graph_from_answer(ask("decompose", decompose_prompt(target)), target)
    assert graph.status == "valid" and graph.target == target.replace("_", " ")
    caption = ask("caption", caption_prompt())
    assert caption.startswith(("I see", "An empty"))
    assert parse_done(ask("stop", stop_prompt(target))).value in (0, 1)
    # Walk to the goal and face it: the target is seen close by and the stand-in votes stop.
    follower = ShortestPathFollower(env3.world, target)
    for _ in range(30):
        action = follower.act(env3.pose)
        if action.is_stop:
            break
        obs, *_ = env3.step(action)
    _, oid = env3.world.distance_to_goal(env3.pose.x, env3.pose.y, target)
    goal = env3.spec.object(oid)
    face = wrap_angle(math.atan2(goal.y - env3.pose.y, goal.x - env3.pose.x) - env3.pose.yaw)
    obs, *_ = env3.step(Action.move(0.0, face))
    per = perceive(obs.rgb, obs.depth, obs.segmentation, labels)
    seen = [o for o in per["objects"] if o["category"] == target]
    assert seen, "the target is in view at its viewpoint"
    vote = parse_done(ask("stop", stop_prompt(target))).value
    assert vote == (1 if 0 < seen[0]["near_depth_m"] <= 1.2 else 0)


def test_a_doorway_is_in_the_segmentation_of_some_frame(env3):
    # Turning on the spot in the start room shows at least one door frame.
    env3.reset(seed=1)
    ids: set[int] = set()
    for _ in range(12):
        obs, *_ = env3.step(Action.move(0.0, math.radians(30)))
        ids.update(int(i) for i in np.unique(obs.segmentation))
    assert any(i >= DOOR_ID_BASE for i in ids)


CHILD = """
import pickle, sys
from doraemon_replay.vlm.standin import StandinVlm
from doraemon_replay.config import Config, apply_overrides
req, overrides = pickle.load(open(sys.argv[1], "rb"))
text = StandinVlm(apply_overrides(Config(), overrides).vlm).generate(req).text
assert "mujoco" not in sys.modules and "doraemon_replay.sim" not in sys.modules
print(text, end="")
"""


@pytest.mark.parametrize("profile", ["perfect", "noisy"])
def test_answer_depends_only_on_the_request_in_another_process(env3, tmp_path, profile):
    """The same request, rebuilt in a process with no simulator and no house, gets the same
    answer text."""
    from doraemon_replay.agent.annotate import annotate, label_positions
    from doraemon_replay.agent.proposer import Candidate

    overrides = [f"vlm.standin.profile={profile}"]
    obs, info = env3.reset(seed=3)
    target = info["episode"].task.category
    cands = [Candidate(0, 0.0, math.pi, 0.0, (0.0, 0.0), None, False, "turn_around"),
             Candidate(1, 1.0, 0.3, 1.5, (1.0, 0.3), (100.0, 120.0), False),
             Candidate(2, 1.2, -0.3, 1.8, (1.2, -0.3), (220.0, 118.0), True)]
    image = annotate(obs.rgb, cands)
    per = with_arrows(perceive(obs.rgb, obs.depth, obs.segmentation, detector_labels(env3.spec)),
                      label_positions(cands, image.shape))
    req = VlmRequest(role="exec", model="standin-1:" + profile, prompt=exec_prompt(
        target, [c.to_dict() for c in cands], [], GRAPH), images=(image,), perception=(per,))
    here = StandinVlm(apply_overrides(Config(), overrides).vlm).generate(req).text
    blob = tmp_path / "req.pkl"
    # Through JSON first: the perception is plain data.
    req = VlmRequest(role=req.role, model=req.model, prompt=req.prompt, images=req.images,
                     perception=tuple(json.loads(json.dumps(p)) for p in req.perception or ()))
    blob.write_bytes(pickle.dumps((req, overrides)))
    out = subprocess.run([sys.executable, "-c", CHILD, str(blob)], capture_output=True, text=True,
                         cwd=ROOT, check=True,
                         env={"PATH": "/usr/bin:/bin", "PYTHONPATH": str(ROOT)})
    assert out.stdout == here


def test_vlm_flag_sets_the_configs_backend_and_oracle_is_the_old_name(capsys):
    from doraemon_replay.cli import common
    from doraemon_replay.cli.main import build_parser

    common._NOTICED.clear()
    args = build_parser().parse_args(["record", "--house-seed", "3", "--out", "x", "--vlm",
                                      "gemini"])
    assert common.config_from(args).vlm.backend == "gemini"
    for _ in range(2):
        args = build_parser().parse_args(["record", "--house-seed", "3", "--out", "x", "--vlm",
                                          "oracle"])
        assert common.config_from(args).vlm.backend == "standin" and args.vlm == "standin"
    err = capsys.readouterr().err
    assert err.count("old name") == 1  # said once
    args = build_parser().parse_args(["record", "--house-seed", "3", "--out", "x"])
    assert common.config_from(args).vlm.backend == "standin"
