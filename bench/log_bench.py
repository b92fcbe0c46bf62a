"""Log figures: bytes per step, record overhead, read throughput, streamed-read memory."""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

from bench.common import peak_rss_mib
from doraemon_replay.agent.core import Agent
from doraemon_replay.config import Config, apply_overrides
from doraemon_replay.log.reader import EpisodeLog
from doraemon_replay.sim.env import NavEnv
from doraemon_replay.vlm.cache import CachedVlm
from doraemon_replay.vlm.standin import StandinVlm
from doraemon_replay.world.generator import generate_house
from doraemon_replay.world.parts import detector_labels
from recorders.mcap_recorder import McapRecorder
from recorders.runner import run_episode
from recorders.sim_record import embedder

LONG = ["stop.consecutive_votes=1000", "ablation.nav_ensurance=false"]


def _episode(out: Path | None, overrides: list[str], index: int = 0) -> tuple[float, int, Path | None]:
    config = apply_overrides(Config(), overrides)
    env = NavEnv(generate_house(3), config)
    emb = embedder("minilm")
    backend = StandinVlm(config.vlm)
    rec = (McapRecorder(out, config=config, house=env.house, vlm_backend=backend.name,
                        vlm_model=backend.model, embedder=emb.name, overwrite=True)
           if out else None)
    vlm = CachedVlm(backend, mode="record", sink=rec.vlm_sink if rec else None)
    agent = Agent(config, vlm, emb, model=backend.model, labels=detector_labels(env.spec))
    t0 = time.perf_counter()
    result = run_episode(env, agent, index, observers=[rec] if rec else [], keep_records=False)
    dt = time.perf_counter() - t0
    env.close()
    return dt, result.steps, rec.path if rec else None


READ_SNIPPET = """
import sys
from doraemon_replay.log.reader import EpisodeLog
with EpisodeLog(sys.argv[1]) as log:
    n = sum(1 for _ in log.frames())
print(n)
"""


def _read_rss(path: Path) -> float:
    return peak_rss_mib(READ_SNIPPET, str(path))


def run() -> dict[str, tuple[float, str]]:
    figs: dict[str, tuple[float, str]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        tmpd = Path(tmp)
        steps_cfg = [*LONG, "sim.max_steps=40"]
        _episode(None, steps_cfg)  # warm-up: embedder, GL
        off = [_episode(None, steps_cfg)[0] for _ in range(2)]
        on = []
        path = None
        for _ in range(2):
            dt, steps, path = _episode(tmpd, steps_cfg)
            on.append(dt)
        assert path is not None
        figs["log_bytes_per_step_640x360"] = (path.stat().st_size / steps, "bytes")
        figs["record_overhead_ratio"] = (min(on) / min(off), "x")
        t0 = time.perf_counter()
        with EpisodeLog(path) as log:
            n = sum(1 for _ in log.frames())
        figs["read_steps_per_s_with_decode"] = (n / (time.perf_counter() - t0), "steps/s")
        many = tmpd / "many"
        many.mkdir()
        for i in range(1000):
            os.link(path, many / f"log{i:04d}.mcap")
        t0 = time.perf_counter()
        for p in sorted(many.iterdir()):
            with EpisodeLog(p) as log:
                log.topics()
        figs["summary_read_1000_logs_s"] = (time.perf_counter() - t0, "s")
        figs["read_peak_rss_mib_40_steps"] = (_read_rss(path), "MiB")
        (tmpd / "long").mkdir()
        _, long_steps, long_path = _episode(tmpd / "long", [*LONG, "sim.max_steps=500"])
        assert long_path is not None
        figs["read_peak_rss_mib_500_steps"] = (_read_rss(long_path), "MiB")
        figs["long_log_steps"] = (float(long_steps), "steps")
    return figs
