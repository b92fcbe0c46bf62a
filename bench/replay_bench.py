"""Replay figures at 640x360: strict replay vs read + decode, what-if rate, memory over 100 logs."""

from __future__ import annotations

import os
import shutil
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

from bench.common import peak_rss_mib
from doraemon_replay.config import Config
from doraemon_replay.log.reader import EpisodeLog
from doraemon_replay.replay.strict import replay_log
from doraemon_replay.replay.whatif import whatif_log
from recorders.sim_record import RecordJob, record_episode

MEMORY_SNIPPET = """
import sys
from doraemon_replay.replay.strict import replay_log
ok = all(replay_log(p).ok for p in sys.argv[1:])
assert ok
"""


def run() -> dict[str, tuple[float, str]]:
    tmp = Path(tempfile.mkdtemp())
    try:
        logs = []
        for index in range(3):
            res = record_episode(RecordJob(3, index, str(tmp), Config().to_dict()))
            logs.append(Path(res["path"]))
        steps = 0
        t0 = time.perf_counter()
        for p in logs:
            with EpisodeLog(p) as log:
                steps += sum(1 for _ in log.frames(segmentation=False))
        read = steps / (time.perf_counter() - t0)
        t0 = time.perf_counter()
        reports = [replay_log(p) for p in logs]
        replay = steps / (time.perf_counter() - t0)
        assert all(r.ok for r in reports)
        t0 = time.perf_counter()
        runs = 0
        for p in logs:
            for setting in (["retrieval.top_k=4"], ["stuck.window=5"]):
                whatif_log(p, setting)
                runs += 1
        sweep_rate = runs / (time.perf_counter() - t0)
        many = tmp / "many"
        many.mkdir()
        paths = []
        for i in range(100):
            target = many / f"log{i:03d}.mcap"
            os.link(logs[i % len(logs)], target)
            paths.append(str(target))
        rss = peak_rss_mib(MEMORY_SNIPPET, *paths)
        from doraemon_replay.viz.rerun_view import build

        longest = max(logs, key=lambda p: EpisodeLog(p).topics().get("/doraemon/step", 0))
        with EpisodeLog(longest) as log:
            view_steps = log.topics().get("/doraemon/step", 0)
        t0 = time.perf_counter()
        rrd = tmp / "view.rrd"
        build([longest], save=rrd, spawn=False)
        view_s = time.perf_counter() - t0
        view_mb = rrd.stat().st_size / 1e6
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return {"replay_steps_per_s_640x360": (replay, "steps/s"),
            "read_decode_steps_per_s_640x360": (read, "steps/s"),
            "replay_vs_read_ratio": (read / replay, "x"),
            "whatif_runs_per_s": (sweep_rate, "log*setting/s"),
            "replay_100_logs_peak_rss_mib": (rss, "MiB"),
            "view_rrd_s": (view_s, "s"), "view_rrd_mb": (view_mb, "MB"),
            "view_rrd_steps": (float(view_steps), "steps")}
