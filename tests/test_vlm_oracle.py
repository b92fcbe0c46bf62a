"""The oracle stand-in answers every role from real MuJoCo frames, through the real parser."""

from __future__ import annotations

import math

import numpy as np

from doraemon_replay.sim.follower import ShortestPathFollower
from doraemon_replay.types import Action, wrap_angle
from doraemon_replay.vlm.cache import CachedVlm
from doraemon_replay.vlm.context import frame_objects
from doraemon_replay.vlm.knowledge import graph_from_answer
from doraemon_replay.vlm.oracle import OracleVlm
from doraemon_replay.vlm.parsing import parse_action, parse_done
from doraemon_replay.vlm.prompts import caption_prompt, decompose_prompt, exec_prompt, stop_prompt
from doraemon_replay.vlm.types import VlmRequest


def _candidates(obs, n=5, r=1.0):
    """Arrows on the floor at fixed angles, projected into the image."""
    out = [{"id": 0, "r": 0.0, "theta": math.pi, "explored": False}]
    inv = np.linalg.inv(obs.t_world_camera)
    k = obs.intrinsics
    for i, theta in enumerate(np.linspace(-0.9, 0.9, n), start=1):
        yaw = obs.pose.yaw + theta
        end = np.array([obs.pose.x + r * math.cos(yaw), obs.pose.y + r * math.sin(yaw), 0.0, 1.0])
        cam = inv @ end
        px = [k.fx * cam[0] / cam[2] + k.cx, k.fy * cam[1] / cam[2] + k.cy]
        out.append({"id": i, "r": r, "theta": float(theta), "endpoint_px": px,
                    "endpoint_xy": [float(end[0]), float(end[1])], "explored": i % 2 == 0})
    return out


def _ask(vlm, role, prompt, obs, ctx):
    return vlm.generate(VlmRequest(role=role, model="oracle", prompt=prompt, images=(obs.rgb,),
                                   context=ctx, step=obs.step)).text


def test_oracle_answers_every_role_from_real_frames(env3):
    categories = {o.id: o.category for o in env3.spec.objects}
    vlm = CachedVlm(OracleVlm(), mode="record")
    obs, info = env3.reset(seed=0)
    target = info["episode"].task.category
    ctx = {"target": target, "objects": frame_objects(obs, categories),
           "candidates": _candidates(obs)}
    graph = graph_from_answer(_ask(vlm, "decompose", decompose_prompt(target), obs, ctx), target)
    assert graph.status == "valid" and graph.target == target.replace("_", " ")
    caption = _ask(vlm, "caption", caption_prompt(), obs, ctx)
    visible = {o["category"] for o in ctx["objects"]}
    assert all(c.replace("_", " ") in caption for c in visible) and caption.startswith(
        ("I see", "An empty"))
    answer = _ask(vlm, "exec", exec_prompt(target, ctx["candidates"], [], graph.summary()), obs, ctx)
    parsed = parse_action(answer, [c["id"] for c in ctx["candidates"]])
    assert parsed.value is not None and parsed.method == "last_json"
    assert parse_done(_ask(vlm, "stop", stop_prompt(target), obs, ctx)).value in (0, 1)

    # Walk to the goal and face the object: the oracle votes stop and points at it.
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
    ctx = {"target": target, "objects": frame_objects(obs, categories),
           "candidates": _candidates(obs)}
    seen = [o for o in ctx["objects"] if o["category"] == target]
    assert seen, "the target is in view at its viewpoint"
    assert parse_done(_ask(vlm, "stop", stop_prompt(target), obs, ctx)).value == (
        1 if seen[0]["near_depth_m"] <= 1.2 else 0)
    answer = _ask(vlm, "exec", exec_prompt(target, ctx["candidates"], [], ""), obs, ctx)
    chosen = parse_action(answer, [c["id"] for c in ctx["candidates"]]).value
    ends = {c["id"]: c["endpoint_xy"] for c in ctx["candidates"] if c["id"]}
    nearest = min(ends, key=lambda i: (math.dist(ends[i], seen[0]["xy"]), i))
    assert chosen == nearest


def test_oracle_without_ground_truth_says_so():
    vlm = OracleVlm()
    text = vlm.generate(VlmRequest(role="caption", model="oracle", prompt="describe",
                                   context={"objects": None})).text
    assert "cannot caption" in text
    stop = vlm.generate(VlmRequest(role="stop", model="oracle", prompt="stop?",
                                   context={"objects": None, "target": "bed"})).text
    assert parse_done(stop).value == 0


def test_oracle_is_deterministic(env3):
    obs, info = env3.reset(seed=2)
    categories = {o.id: o.category for o in env3.spec.objects}
    ctx = {"target": info["episode"].task.category, "objects": frame_objects(obs, categories),
           "candidates": _candidates(obs)}
    answers = {OracleVlm().generate(VlmRequest(role="exec", model="o", prompt="p",
                                               context=ctx)).text for _ in range(3)}
    assert len(answers) == 1
