"""Replay figures at 640x360 over logs recorded by ``doraemon record``: ``doraemon replay``
against a plain read + decode of the same logs (marginal cost per step, so start-up cancels),
the what-if rate, replay memory over 100 logs and the ``.rrd`` export."""

from __future__ import annotations

import os
import time
from collections.abc import Sequence
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

from bench.common import doraemon, marginal_ms, peak_rss_mib
from bench.workload import DEPTH, RGB, Workload, plain_read_fresh
from doraemon_replay.log.reader import EpisodeLog
from doraemon_replay.replay.whatif import whatif_log

MEMORY_SNIPPET = """
import sys
from doraemon_replay.replay.strict import replay_log
ok = all(replay_log(p).ok for p in sys.argv[1:])
assert ok
"""


def _replay(paths: Sequence[Path]) -> tuple[float, float]:
    return doraemon("replay", *map(str, paths))  # exit 0: every step of every log matched


def run(work: Workload, rounds: int = 9) -> dict[str, tuple[float, str]]:
    one, many = work.logs, work.many
    extra = work.steps_many - work.steps
    read, read_cpu = [], []
    runs: dict[str, list[float]] = {"w1": [], "c1": [], "w2": [], "c2": []}
    for _ in range(rounds):  # interleaved, so a change in the machine's load hits both
        wall, cpu = plain_read_fresh(many, [RGB, DEPTH])
        read.append(wall / work.steps_many * 1000)
        read_cpu.append(cpu / work.steps_many * 1000)
        (w1, c1), (w2, c2) = _replay(one), _replay(many)
        for key, value in (("w1", w1), ("c1", c1), ("w2", w2), ("c2", c2)):
            runs[key].append(value)
    replay = marginal_ms(runs["w1"], runs["w2"], extra)
    replay_cpu = marginal_ms(runs["c1"], runs["c2"], extra)
    figs = {"replay_ms_per_step_640x360": (replay, "ms"),
            "replay_steps_per_s_640x360": (1000.0 / replay, "steps/s"),
            "read_decode_rgb_depth_ms_per_step_640x360": (min(read), "ms"),
            "replay_vs_read_ratio": (replay / min(read), "x"),
            "replay_cpu_ms_per_step_640x360": (replay_cpu, "ms"),
            "read_decode_rgb_depth_cpu_ms_per_step_640x360": (min(read_cpu), "ms"),
            "replay_vs_read_cpu_ratio": (replay_cpu / min(read_cpu), "x")}
    t0 = time.perf_counter()
    runs = 0
    for p in one[:3]:
        for setting in (["retrieval.top_k=4"], ["stuck.window=5"]):
            whatif_log(p, setting)
            runs += 1
    sweep_rate = runs / (time.perf_counter() - t0)
    hundred = [str(work.many[i % len(work.many)]) for i in range(100)]
    rss = peak_rss_mib(MEMORY_SNIPPET, *hundred)
    from doraemon_replay.viz.rerun_view import build

    longest = max(one, key=lambda p: EpisodeLog(p).topics().get("/doraemon/step", 0))
    with EpisodeLog(longest) as log:
        view_steps = log.topics().get("/doraemon/step", 0)
    t0 = time.perf_counter()
    rrd = work.folder / "view.rrd"
    build([longest], save=rrd, spawn=False)
    view_s = time.perf_counter() - t0
    view_mb = rrd.stat().st_size / 1e6
    return {**figs, "whatif_runs_per_s": (sweep_rate, "log*setting/s"),
            "replay_100_logs_peak_rss_mib": (rss, "MiB"),
            "view_rrd_s": (view_s, "s"), "view_rrd_mb": (view_mb, "MB"),
            "view_rrd_steps": (float(view_steps), "steps")}
