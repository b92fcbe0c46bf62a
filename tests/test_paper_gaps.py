"""The agent's gaps against the paper, each closed with a test: TopK in the prompt, obstacle
clearance, exact discrete steps, precision mode switching off, the prompt's stage rules, the
authors' short-arrow rule, and hierarchy rebuilds in strict replay."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from doraemon_replay.agent.core import Agent
from doraemon_replay.agent.exploration import ExplorationMap
from doraemon_replay.agent.memory import MemoryNode
from doraemon_replay.agent.proposer import ActionProposer, ground_points, ray_distances
from doraemon_replay.agent.retrieval import RetrievalResult, Scored
from doraemon_replay.config import Config, ProposerConfig, apply_overrides, preset
from doraemon_replay.numeric.metrics import discrete_steps
from doraemon_replay.numeric.quantize import as_logged
from doraemon_replay.types import Action, Task
from doraemon_replay.vlm.cache import CachedVlm
from doraemon_replay.vlm.prompts import exec_prompt
from doraemon_replay.vlm.standin import StandinVlm

ROOT = Path(__file__).resolve().parents[1]
GOLDEN = sorted((ROOT / "fixtures" / "golden").glob("*.mcap"))


def _agent(config: Config, vlm=None) -> Agent:
    backend = StandinVlm(config.vlm)
    return Agent(config, vlm or CachedVlm(backend, mode="record"), None, model=backend.model)


@pytest.mark.parametrize("top_k", [4, 8, 12])
def test_all_top_k_ranked_entries_reach_the_exec_prompt(top_k):
    cfg = apply_overrides(Config(), [f"retrieval.top_k={top_k}", "ablation.dorsal_stream=false"])
    agent = _agent(cfg)
    agent.reset(Task("chair"), seed=0)
    for i in range(12):
        agent.topo.add(MemoryNode(i, i, float(i), float(i), 0.0, 0.0, f"a table number {i}",
                                  ("table",), np.ones(4, np.float32) / 2, 0.5))
    ranked = [Scored(f"L3:{i}", 3, 0.9 - i * 0.01, 0.5, 0.5, 0.5, 0.5) for i in range(12)]
    result = RetrievalResult(ranked[:top_k], [], False)

    class Obs:
        step = 20
        pose = type("P", (), {"x": 0.0, "y": 0.0, "yaw": 0.0})()

    lines = agent._memory_text(result, Obs())  # type: ignore[arg-type]
    assert len(lines) == top_k
    assert "bearing" in lines[0] and "steps ago" in lines[0]


def test_top_k_4_and_12_give_different_exec_prompts_in_a_run(env3):
    from doraemon_replay.vlm.embedders import MiniLmEmbedder
    from recorders.runner import run_episode

    emb = MiniLmEmbedder()
    prompts = {}
    for k in (4, 12):
        cfg = apply_overrides(Config(), ["sim.width=160", "sim.height=90", f"retrieval.top_k={k}",
                                         "sim.max_steps=24", "memory.update_interval=1",
                                         "memory.sample_distance=0.1"])
        backend = StandinVlm(cfg.vlm)
        from doraemon_replay.world.parts import detector_labels

        agent = Agent(cfg, CachedVlm(backend, mode="record"), emb, model=backend.model,
                      labels=detector_labels(env3.spec))
        result = run_episode(env3, agent, 0)
        prompts[k] = [v.prompt for r in result.records for v in r.decision.vlm
                      if v.role == "exec"]
        prompts[k, "lines"] = max(p.split("Relevant memory (most relevant first):\n")[1]
                                  .split("\n\n")[0].count("\n") + 1 for p in prompts[k])
    assert prompts[4] != prompts[12]
    assert prompts[4, "lines"] <= 4 < prompts[12, "lines"]


def _frame(env3, seed=0, turn=0.0):
    obs, _ = env3.reset(seed=seed)
    if turn:
        obs, *_ = env3.step(Action.move(0.0, turn))
    return as_logged(obs)


def _proposer(env3, cfg: ProposerConfig, obs) -> ActionProposer:
    return ActionProposer(cfg, env3.config.sim, ExplorationMap(
        (obs.pose.x, obs.pose.y), resolution=cfg.exploration_resolution,
        thickness_m=cfg.ray_thickness, threshold=cfg.explore_threshold))


def test_min_obstacle_clearance_bounds_every_arrow(env3):
    changed = False
    for seed, turn in ((0, 0.0), (1, 1.0), (2, -1.5), (4, 2.5)):
        obs = _frame(env3, seed, turn)
        lengths = {}
        for clearance in (0.0, 0.5, 0.9):
            cfg = ProposerConfig(min_obstacle_clearance=clearance)
            prop = _proposer(env3, cfg, obs)
            cands, _ = prop.propose(obs)
            _, obstacle = ray_distances(ground_points(obs, env3.config.sim,
                                                      cfg.navigable_height_tol),
                                        prop.thetas, env3.config.sim.agent_radius)
            for c in cands:
                if c.kind != "arrow":
                    continue
                k = int(np.argmin(np.abs(prop.thetas - c.theta)))
                assert c.r <= obstacle[k] - clearance + 5e-5  # r is rounded to 0.1 mm
            lengths[clearance] = sorted((round(c.theta, 6), c.r) for c in cands)
        changed |= lengths[0.0] != lengths[0.9]
    assert changed, "a larger clearance shortened or removed some arrow"


def test_discrete_steps_use_the_proposers_exact_angles(env3):
    obs = _frame(env3, 0)
    cfg = ProposerConfig()
    prop = _proposer(env3, cfg, obs)
    cands, _ = prop.propose(obs)
    step = 2 * math.pi / cfg.rotation_bins
    for c in cands:
        if c.kind != "arrow":
            continue
        bins = round(c.theta / step)
        assert c.theta == float(prop.thetas[np.argmin(np.abs(prop.thetas - c.theta))])
        expected_turns = math.ceil(abs(bins) * 360 / cfg.rotation_bins / 30.0 - 1e-9)
        moves = math.ceil(c.r / 0.25 - 1e-9)
        assert discrete_steps("move", c.r, c.theta) == max(moves + expected_turns, 1)
    # Every bin multiple of 30 deg is exactly that many turns, and so is its old rounded form.
    for k in range(-10, 11, 5):
        theta = float(k * step)
        assert discrete_steps("move", 0.0, theta) == max(abs(k) // 5, 1)
        assert discrete_steps("move", 0.0, round(theta, 6)) == max(abs(k) // 5, 1)


class _Votes(StandinVlm):
    """The stand-in, but with a scripted stop vote per step."""

    def __init__(self, votes):
        super().__init__()
        self.votes = votes

    def _stop(self, request, draws):
        return f'{{"done": {self.votes[request.step]}}}'


@pytest.mark.parametrize("off_after", [0, 2, 3])
def test_precision_mode_switches_off_after_negative_votes(env3, off_after):
    votes = [1, 0, 0, 0, 0, 0, 0]
    cfg = apply_overrides(Config(), ["sim.width=160", "sim.height=90",
                                     "ablation.dorsal_stream=false",
                                     f"precision.off_after_negative_votes={off_after}"])
    agent = _agent(cfg, CachedVlm(_Votes(votes), mode="record"))
    obs, info = env3.reset(seed=0)
    task = info["episode"].task
    agent.reset(task, seed=0)
    events = []
    active = []
    for _ in range(len(votes)):
        d = agent.step(as_logged(obs), task)
        events.append(d.precision_event)
        active.append(d.precision["active"])
        obs, *_ = env3.step(d.action)
    assert events[0] == "on" and active[0]
    if off_after == 0:
        assert all(active) and events.count("off") == 0
    else:
        assert events[off_after] == "off" and not active[off_after]
        assert all(active[:off_after]) and not any(active[off_after:])


def test_exec_prompt_has_the_papers_stage_4_and_6_rules():
    prompt = exec_prompt("chair", [{"id": 0, "r": 0, "theta": math.pi}], [], "target: chair")
    stage4 = next(line for line in prompt.splitlines() if line.startswith("4."))
    stage6 = next(line for line in prompt.splitlines() if line.startswith("6."))
    assert "action 0" in stage4 and "turn around" in stage4
    for rule in ("closed doors", "windows", "stairs", "dead ends"):
        assert rule in stage6


def test_authors_short_arrow_rule_drops_arrows_by_length(env3):
    assert preset("authors_code").proposer.short_arrow_rule == "length"
    assert preset("paper").proposer.short_arrow_rule == "free_distance"
    shorter_kept = False
    for seed, turn in ((0, 0.0), (1, 1.0), (2, -1.5), (4, 2.5), (5, 0.7)):
        obs = _frame(env3, seed, turn)
        by_rule = {}
        for rule in ("free_distance", "length"):
            cfg = ProposerConfig(short_arrow_rule=rule)
            cands, _ = _proposer(env3, cfg, obs).propose(obs)
            by_rule[rule] = [c for c in cands if c.kind == "arrow"]
        assert all(c.r > 0.75 for c in by_rule["length"])
        shorter_kept |= any(c.r <= 0.75 for c in by_rule["free_distance"])
    assert shorter_kept, "the paper's rule keeps some arrow of length <= 0.75 m"


def test_strict_replay_compares_hierarchy_rebuilds(monkeypatch):
    from doraemon_replay.agent import hierarchy
    from doraemon_replay.replay.strict import replay_log

    log = GOLDEN[0]
    assert replay_log(log).ok
    original = hierarchy.Hierarchy.to_dict

    def edited(self):
        d = original(self)
        d["built_at_step"] = -1
        return d

    monkeypatch.setattr(hierarchy.Hierarchy, "to_dict", edited)
    report = replay_log(log)
    assert not report.ok and report.first.field.startswith("rebuild")
