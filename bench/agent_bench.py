"""Agent figures: per-step time without VLM latency at 640x360, retrieval and rebuild scaling."""

from __future__ import annotations

import math
import os
import time

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")

from doraemon_replay.agent.ensurance import StuckDetector
from doraemon_replay.agent.exploration import ExplorationMap
from doraemon_replay.agent.hierarchy import build_hierarchy
from doraemon_replay.agent.memory import MemoryNode
from doraemon_replay.agent.proposer import ActionProposer
from doraemon_replay.agent.retrieval import Query, retrieve
from doraemon_replay.config import Config
from doraemon_replay.quantize import as_logged
from doraemon_replay.sim.env import NavEnv
from doraemon_replay.types import Action
from doraemon_replay.world.generator import generate_house


def _nodes(n: int, rng: np.random.Generator) -> list[MemoryNode]:
    side = max(10.0, math.sqrt(n) * 0.6)
    out = []
    for i in range(n):
        e = rng.normal(size=384).astype(np.float32)
        out.append(MemoryNode(i, i, i * 3.0, float(rng.uniform(0, side)), float(rng.uniform(0, side)),
                              0.0, "", ("chair", "kitchen") if i % 3 else ("bed",),
                              e / np.linalg.norm(e), 0.5))
    return out


def frames(n: int = 30) -> list:
    env = NavEnv(generate_house(3), Config())
    obs, _ = env.reset(seed=0)
    rng = np.random.default_rng(0)
    out = [as_logged(obs)]
    for _ in range(n - 1):
        obs, *_ = env.step(Action.move(float(rng.uniform(0, 1.5)), float(rng.uniform(-2, 2))))
        out.append(as_logged(obs))
    env.close()
    return out


def run() -> dict[str, tuple[float, str]]:
    cfg = Config()
    figs: dict[str, tuple[float, str]] = {}
    obs_list = frames()
    proposer = ActionProposer(cfg.proposer, cfg.sim, ExplorationMap((0.0, 0.0)))
    proposer.propose(obs_list[0])
    t0 = time.perf_counter()
    for o in obs_list:
        proposer.propose(o)
    prop_ms = (time.perf_counter() - t0) / len(obs_list) * 1000
    rng = np.random.default_rng(1)
    nodes = _nodes(40, rng)
    det = StuckDetector(cfg.stuck)
    t0 = time.perf_counter()
    for o in obs_list:
        det.update(o.pose, node_added=False)
    stuck_ms = (time.perf_counter() - t0) / len(obs_list) * 1000
    h = build_hierarchy(nodes, cfg.memory, step=40)
    q = Query(nodes[0].embedding, ("chair",), 1.0, 1.0, 100.0, 40)
    t0 = time.perf_counter()
    for _ in range(len(obs_list)):
        retrieve(h, nodes, q, cfg.retrieval)
    retrieval_ms = (time.perf_counter() - t0) / len(obs_list) * 1000
    t0 = time.perf_counter()
    build_hierarchy(nodes, cfg.memory, step=40)
    # one rebuild every rebuild_interval steps, amortised over those steps
    rebuild_ms = (time.perf_counter() - t0) * 1000 / cfg.memory.rebuild_interval
    mem_ms = retrieval_ms + rebuild_ms
    figs["agent_proposer_ms_640x360"] = (prop_ms, "ms")
    figs["agent_memory_ms_40_nodes"] = (mem_ms, "ms")
    figs["agent_stuck_ms"] = (stuck_ms, "ms")
    figs["agent_step_ms_no_vlm_640x360"] = (prop_ms + mem_ms + stuck_ms, "ms")
    for n in (100, 1000, 2000, 10000):
        nodes = _nodes(n, np.random.default_rng(n))
        t0 = time.perf_counter()
        h = build_hierarchy(nodes, cfg.memory, step=n)
        figs[f"hierarchy_rebuild_s_{n}_nodes"] = (time.perf_counter() - t0, "s")
        q = Query(nodes[0].embedding, ("chair",), 1.0, 1.0, n * 3.0, n)
        retrieve(h, nodes, q, cfg.retrieval)
        t0 = time.perf_counter()
        for _ in range(20):
            retrieve(h, nodes, q, cfg.retrieval)
        figs[f"retrieval_ms_{n}_nodes"] = ((time.perf_counter() - t0) / 20 * 1000, "ms")
    return figs
