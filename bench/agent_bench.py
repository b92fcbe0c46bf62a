"""Agent figures: the whole ``Agent.step`` as replay runs it (answers from the log's cache,
embeddings from the log: no model runs) at 640x360, and retrieval / hierarchy scaling."""

from __future__ import annotations

import gc
import math
import os
import time

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")

from bench.workload import Workload
from doraemon_replay.agent.hierarchy import HierarchyCache, build_hierarchy
from doraemon_replay.agent.memory import MemoryNode
from doraemon_replay.agent.retrieval import Query, retrieve
from doraemon_replay.config import Config
from doraemon_replay.log.reader import EpisodeLog
from doraemon_replay.replay.session import rebuild, replay_agent
from doraemon_replay.runtime.thread_limits import one_blas_thread


def _nodes(n: int, rng: np.random.Generator) -> list[MemoryNode]:
    side = max(10.0, math.sqrt(n) * 0.6)
    out = []
    for i in range(n):
        e = rng.normal(size=384).astype(np.float32)
        out.append(MemoryNode(i, i, i * 3.0, float(rng.uniform(0, side)), float(rng.uniform(0, side)),
                              0.0, "", ("chair", "kitchen") if i % 3 else ("bed",),
                              e / np.linalg.norm(e), 0.5))
    return out


def agent_step_ms(work: Workload, passes: int = 5) -> tuple[float, float]:
    """(wall, CPU) mean milliseconds of ``Agent.step`` over every step of the logs, best of
    ``passes`` (frames are decoded beforehand: this is the agent alone, every part of its
    step, on one BLAS thread and with the objects made before each log frozen for the
    garbage collector, as replay runs it)."""
    best, best_cpu = math.inf, math.inf
    for _ in range(passes):
        total, cpu, steps = 0.0, 0.0, 0
        for path in work.logs:
            with EpisodeLog(path) as log:
                rb = rebuild(log)
                frames = [obs for _, obs in log.frames(segmentation=False)]
            agent, _ = replay_agent(rb)
            agent.reset(rb.task, seed=rb.seed)
            gc.freeze()  # as replay_log runs a log (strict._older_objects_frozen)
            try:
                with one_blas_thread():  # as replay_log runs it
                    for obs in frames:
                        t0, c0 = time.perf_counter(), time.thread_time()
                        agent.step(obs, rb.task)
                        total += time.perf_counter() - t0
                        cpu += time.thread_time() - c0
                        steps += 1
            finally:
                gc.unfreeze()
        best = min(best, total / steps * 1000)
        best_cpu = min(best_cpu, cpu / steps * 1000)
    return best, best_cpu


def _incremental_rebuild_s(nodes: list[MemoryNode], cfg: Config) -> float:
    """CPU seconds of one rebuild as the agent makes it: with its episode's cache, after the
    nodes one rebuild interval adds (a node every ``update_interval`` steps), mean of five."""
    per = max(1, math.ceil(cfg.memory.rebuild_interval / cfg.memory.update_interval))
    start = len(nodes) - 6 * per
    cache = HierarchyCache()
    build_hierarchy(nodes[:start], cfg.memory, step=start, cache=cache)
    cpu = 0.0
    for k in range(1, 6):
        upto = start + k * per
        c0 = time.process_time()
        build_hierarchy(nodes[:upto], cfg.memory, step=upto, cache=cache)
        cpu += time.process_time() - c0
    return cpu / 5


def run(work: Workload) -> dict[str, tuple[float, str]]:
    cfg = Config()
    wall, cpu = agent_step_ms(work)
    figs: dict[str, tuple[float, str]] = {"agent_step_ms_as_replayed_640x360": (wall, "ms"),
                                          "agent_step_cpu_ms_as_replayed_640x360": (cpu, "ms")}
    for n in (100, 1000, 2000, 10000):
        nodes = _nodes(n, np.random.default_rng(n))
        t0 = time.perf_counter()
        h = build_hierarchy(nodes, cfg.memory, step=n)
        figs[f"hierarchy_rebuild_s_{n}_nodes"] = (time.perf_counter() - t0, "s")
        figs[f"hierarchy_rebuild_s_{n}_nodes_as_the_agent_runs_it"] = (
            _incremental_rebuild_s(nodes, cfg), "s")
        q = Query(nodes[0].embedding, ("chair",), 1.0, 1.0, n * 3.0, n)
        retrieve(h, nodes, q, cfg.retrieval)
        t0 = time.perf_counter()
        for _ in range(20):
            retrieve(h, nodes, q, cfg.retrieval)
        figs[f"retrieval_ms_{n}_nodes"] = ((time.perf_counter() - t0) / 20 * 1000, "ms")
    return figs
