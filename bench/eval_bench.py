"""Evaluator figures: 1 000 logs of 40 steps at 640x360, with and without the paper AORI."""

from __future__ import annotations

import math
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")

from doraemon_replay.config import Config
from doraemon_replay.log.writer import LogWriter
from doraemon_replay.quantize import as_logged
from doraemon_replay.sim.env import NavEnv
from doraemon_replay.types import Action
from doraemon_replay.world.generator import generate_house

DISTINCT = 10  # distinct logs; the rest of the 1 000 are hard links to them
STEPS = 40


def make_logs(folder: Path, n: int = 1000) -> list[Path]:
    """Synthetic logs (a random walk in a real house, real frames): they need no agent."""
    config = Config()
    env = NavEnv(generate_house(3), config)
    meta_base = {"schema_version": "1.0", "toolkit_version": "bench", "source": "sim",
                 "config": config.to_json()}
    distinct = []
    for k in range(DISTINCT):
        obs, _ = env.reset(seed=k)
        path = folder / f"base{k:02d}.mcap"
        rng = np.random.default_rng(k)
        with LogWriter(path, {**meta_base, "episode": "{}"}) as w:
            total = 0.0
            for i in range(STEPS):
                seen = as_logged(obs)
                w.frame(seen)
                a = Action.move(float(rng.uniform(0, 1.5)), float(rng.uniform(-2, 2)))
                obs, _, _, _, inf = env.step(a) if i < STEPS - 1 else (obs, 0, 0, 0, {
                    "moved": 0.0, "pose_after": env.pose})
                total += inf["moved"]
                w.json("/doraemon/step", seen.t_ns, {
                    "step": i, "t_ns": seen.t_ns, "pose": seen.pose.to_dict(),
                    "pose_after": inf["pose_after"].to_dict(), "moved": inf["moved"],
                    "action": a.to_dict(), "candidates": None, "chosen": None,
                    "camera_pose": [float(v) for v in seen.t_world_camera.reshape(-1)]})
                w.end_step()
            w.json("/doraemon/episode", seen.t_ns, {"success": None, "spl": None,
                                                     "path_length": total, "steps": STEPS,
                                                     "stop_reason": "max_steps",
                                                     "geodesic_distance": None})
        distinct.append(path)
    env.close()
    out = []
    for i in range(n):
        p = folder / f"log{i:04d}.mcap"
        os.link(distinct[i % DISTINCT], p)
        out.append(p)
    return out


def _cli(args: list[str]) -> float:
    exe = Path(sys.executable).parent / "doraemon"
    t0 = time.perf_counter()
    subprocess.run([str(exe), *args], check=True, capture_output=True)
    return time.perf_counter() - t0


def paper_aori_costs(path: Path) -> dict[str, tuple[float, str]]:
    """The paper AORI's own cost per step, and the depth decode it needs, measured apart."""
    from doraemon_replay.log.reader import EpisodeLog, decode_png, intrinsics_from
    from doraemon_replay.metrics import AoriPaper, visible_cells
    from doraemon_replay.quantize import mm_to_depth

    with EpisodeLog(path) as log:
        msgs = list(log.messages(["/camera/depth", "/camera/calibration", "/doraemon/step"]))
    depth_msgs = [m for m in msgs if m.topic == "/camera/depth"]
    cal = next(m for m in msgs if m.topic == "/camera/calibration").data
    steps = [m.data for m in msgs if m.topic == "/doraemon/step"]
    t0 = time.perf_counter()
    depths = [mm_to_depth(decode_png(m.data.data, rgb=False)) for m in depth_msgs]
    decode = (time.perf_counter() - t0) / len(depths) * 1000
    k = intrinsics_from(cal).matrix()
    acc = AoriPaper()
    t0 = time.perf_counter()
    for d, s in zip(depths, steps, strict=True):
        acc.update(visible_cells(d, k, np.asarray(s["camera_pose"]).reshape(4, 4), grid=0.1))
    compute = (time.perf_counter() - t0) / len(depths) * 1000
    return {"aori_paper_compute_ms_per_step": (compute, "ms"),
            "depth_decode_ms_per_step_640x360": (decode, "ms")}


def run() -> dict[str, tuple[float, str]]:
    figs: dict[str, tuple[float, str]] = {}
    tmp = Path(tempfile.mkdtemp())
    try:
        logs = make_logs(tmp)
        names = [str(p) for p in logs]
        figs["eval_1000_logs_no_paper_aori_s"] = (_cli(["eval", *names, "--no-paper-aori"]), "s")
        figs["eval_1000_logs_paper_aori_s"] = (_cli(["eval", *names]), "s")
        figs["eval_1000_logs_paper_aori_workers2_s"] = (_cli(["eval", *names, "--workers", "2"]),
                                                        "s")
        figs.update(paper_aori_costs(logs[0]))
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    assert math.isfinite(figs["aori_paper_compute_ms_per_step"][0])
    return figs
