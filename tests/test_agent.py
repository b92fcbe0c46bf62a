"""The agent end to end in MuJoCo with the stand-in VLM and the default embedder; bad inputs."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from doraemon_replay.agent.core import Agent, AgentError
from doraemon_replay.agent.decision import Decision
from doraemon_replay.config import Config, apply_overrides
from doraemon_replay.numeric.quantize import as_logged
from doraemon_replay.sim.env import NavEnv
from doraemon_replay.types import Task
from doraemon_replay.vlm.cache import CachedVlm
from doraemon_replay.vlm.record import VlmRecord
from doraemon_replay.vlm.standin import StandinVlm
from doraemon_replay.world.generator import generate_house
from doraemon_replay.world.parts import detector_labels
from recorders.runner import run_episode

SMALL = ["sim.width=320", "sim.height=180"]


@pytest.fixture(scope="module")
def embedder():
    from doraemon_replay.vlm.embedders import MiniLmEmbedder

    return MiniLmEmbedder()


def make_agent(env, config, embedder, vlm=None):
    backend = StandinVlm(config.vlm)
    vlm = vlm or CachedVlm(backend, mode="record")
    return Agent(config, vlm, embedder, model=backend.model, labels=detector_labels(env.spec))


def test_agent_reaches_targets_in_a_clear_majority_of_easy_episodes(embedder):
    config = apply_overrides(Config(), SMALL)
    wins = total = 0
    for house_seed in range(5):
        env = NavEnv(generate_house(house_seed), config)
        for index in range(4):
            result = run_episode(env, make_agent(env, config, embedder), index, keep_records=False)
            wins += result.success
            total += 1
        env.close()
    # Measured with the perfect stand-in (not a VLM): 17 of 20; the README's command
    # (doraemon record --house-seeds 0-4 --episodes 4 at 320x180, then eval) reproduces it.
    assert wins / total >= 0.65, f"{wins}/{total}"


def test_two_runs_decide_identically_and_decisions_round_trip(embedder):
    config = apply_overrides(Config(), SMALL)
    runs = []
    for _ in range(2):
        env = NavEnv(generate_house(3), config)
        runs.append(run_episode(env, make_agent(env, config, embedder), 0))
        env.close()
    a, b = runs
    assert [r.decision.to_json() for r in a.records] == [r.decision.to_json() for r in b.records]
    for rec in a.records:
        text = rec.decision.to_json()
        data = json.loads(text)
        again = Decision.from_dict({**data, "vlm": [VlmRecord.from_json(v) for v in data["vlm"]]})
        assert again.to_json() == text  # lossless: floats round-trip exactly
    first = a.records[0].decision
    assert first.graph and first.graph["status"] == "valid"
    assert {v.role for v in first.vlm} == {"decompose", "stop", "caption", "exec"}
    added = [r.decision.memory_added for r in a.records if r.decision.memory_added]
    assert added and all(len(m["embedding"]) == 384 for m in added)
    assert any(r.decision.rebuild for r in a.records)
    assert all(r.decision.retrieval is not None for r in a.records if not r.decision.action.is_stop)


@pytest.mark.parametrize("switch", ["dorsal_stream", "ventral_stream", "code_vlm", "nav_ensurance"])
def test_ablations_run(switch, embedder):
    config = apply_overrides(Config(), [*SMALL, f"ablation.{switch}=false", "sim.max_steps=6"])
    env = NavEnv(generate_house(3), config)
    result = run_episode(env, make_agent(env, config, None if switch == "dorsal_stream" else embedder,
                                         ), 1)
    env.close()
    decisions = [r.decision for r in result.records]
    if switch == "dorsal_stream":
        assert all(d.memory_added is None and d.retrieval is None for d in decisions)
    if switch == "nav_ensurance":
        assert all(d.stuck is None and not d.precision["active"] for d in decisions)
    if switch in ("ventral_stream", "code_vlm"):
        assert decisions[0].graph["status"] == "fallback"


def test_bad_frames_give_recorded_decisions_not_crashes(embedder):
    config = apply_overrides(Config(), ["sim.width=160", "sim.height=90"])
    env = NavEnv(generate_house(3), config)
    obs, info = env.reset(seed=0)
    task = info["episode"].task
    agent = make_agent(env, config, embedder)
    agent.reset(task, seed=1)
    obs = as_logged(obs)
    d = agent.step(obs, task)
    assert d.action is not None
    nan = obs.depth.copy()
    nan[::2] = np.nan
    nan[1::4] = np.inf
    d = agent.step(dataclasses.replace(obs, depth=nan, step=1), task)
    assert "bad_depth" in d.flags
    empty = dataclasses.replace(obs, depth=np.zeros_like(obs.depth), step=2)
    d = agent.step(empty, task)
    assert "empty_depth" in d.flags and all(c["r"] == 0.0 for c in d.candidates)
    wall = dataclasses.replace(obs, depth=np.full_like(obs.depth, 0.3), step=3)
    d = agent.step(wall, task)
    assert "no_navigable_pixels" in d.flags and d.action.r == 0.0
    jumped = dataclasses.replace(obs, pose=dataclasses.replace(obs.pose, x=obs.pose.x + 5), step=4)
    assert "pose_jump" in agent.step(jumped, task).flags
    with pytest.raises(AgentError, match="empty"):
        agent.reset(Task(""), seed=0)
    bad_pose = dataclasses.replace(obs, pose=dataclasses.replace(obs.pose, yaw=math.nan), step=5)
    with pytest.raises(AgentError, match="pose"):
        agent.step(bad_pose, task)
    env.close()


def test_malformed_answers_become_recorded_fallbacks(embedder):
    class Garbled(StandinVlm):
        def generate(self, request):
            response = super().generate(request)
            if request.role == "exec":
                return dataclasses.replace(response, text="I would go to 7 maybe")
            return response

    config = apply_overrides(Config(), ["sim.width=160", "sim.height=90", "sim.max_steps=3"])
    env = NavEnv(generate_house(3), config)
    result = run_episode(env, make_agent(env, config, embedder, CachedVlm(Garbled(), mode="record")), 0)
    env.close()
    moves = [r.decision for r in result.records if r.decision.fallback]
    assert moves and "no 'action'" in moves[0].fallback["reason"]
    assert moves[0].chosen == moves[0].fallback["chosen"]
