"""``doraemon view`` over long logs: time and recording size must grow linearly with the steps.

The long logs are synthetic but valid: written through the project's own
``LogWriter`` with a golden log's metadata (its house, config and camera), a
seeded random walk through that house, depth rendered as the floor plane
seen from the camera's real pose and intrinsics, and step, VLM and memory
records shaped as the recorder writes them (a node every 3 steps, a
hierarchy rebuild every 5). A 5 000-step log is written in seconds.

Example:

    .venv/bin/python bench/view_bench.py            # prints and merges into bench/results.json
"""

from __future__ import annotations

import hashlib
import math
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from doraemon_replay.log import schema as topics
from doraemon_replay.log.reader import EpisodeLog
from doraemon_replay.log.records import RECORD_TYPES
from doraemon_replay.log.writer import LogWriter
from doraemon_replay.types import CameraIntrinsics, Observation, Pose

ROOT = Path(__file__).resolve().parents[1]
SOURCE = sorted((ROOT / "fixtures" / "golden").glob("*.mcap"))[0]
CAMERA_HEIGHT = 1.5
PITCH = -0.45
STEPS = (100, 500, 1000, 5000)


def camera_pose(x: float, y: float, yaw: float) -> np.ndarray:
    """The 4x4 world-from-camera pose (OpenCV axes) of the body's camera."""
    fwd = np.array([math.cos(yaw) * math.cos(PITCH), math.sin(yaw) * math.cos(PITCH),
                    math.sin(PITCH)])
    right = np.array([math.sin(yaw), -math.cos(yaw), 0.0])
    down = np.cross(fwd, right)
    t = np.eye(4)
    t[:3, 0], t[:3, 1], t[:3, 2], t[:3, 3] = right, down, fwd, (x, y, CAMERA_HEIGHT)
    return t


def floor_depth(k: CameraIntrinsics, t_wc: np.ndarray) -> np.ndarray:
    """Z-depth (m) of the floor plane, 4 m where a ray misses it within 5 m."""
    v, u = np.mgrid[0:k.height, 0:k.width]
    rays = np.stack([(u - k.cx) / k.fx, (v - k.cy) / k.fy, np.ones(u.shape)], axis=-1)
    dz = rays @ t_wc[2, :3]
    with np.errstate(divide="ignore", invalid="ignore"):
        depth = np.where(dz < -1e-6, -CAMERA_HEIGHT / dz, np.inf)
    return np.where(depth <= 5.0, depth, 4.0).astype(np.float32)


def _key(*parts: Any) -> str:
    return hashlib.sha256(repr(parts).encode()).hexdigest()


def _put(w: LogWriter, topic: str, t_ns: int, data: dict[str, Any]) -> None:
    """Write ``data`` as the typed record of ``topic`` (checked as a reader checks it)."""
    w.record(t_ns, RECORD_TYPES[topic].from_json(data))


def synthetic_log(path: Path, steps: int, *, seed: int = 0) -> Path:
    """Write a valid ``steps``-step log at ``path`` (see the module docstring)."""
    with EpisodeLog(SOURCE) as src:
        raw = dict(src.raw_metadata)
        k, house = src.camera, src.meta.house
    assert k is not None and house is not None, f"{SOURCE} is a sim log with a camera"
    x0, y0, x1, y1 = house["bounds"]
    rooms = house["rooms"]
    rng = np.random.default_rng(seed)
    x, y, yaw = (x0 + x1) / 2, (y0 + y1) / 2, 0.0
    nodes: list[dict[str, Any]] = []
    seg = np.zeros((k.height, k.width), np.int32)
    seg[k.height // 2:, : k.width // 4] = 7
    with LogWriter(path, raw) as w:
        for step in range(steps):
            t_ns = step * 2_000_000_000
            t_wc = camera_pose(x, y, yaw)
            depth = floor_depth(k, t_wc)
            shade = np.clip(depth * 50.0, 0, 255).astype(np.uint8)
            rgb = np.stack([shade, 255 - shade, np.full_like(shade, 90)], axis=-1)
            pose = Pose(x, y, 0.0, yaw)
            w.frame(Observation(rgb=rgb, depth=depth, pose=pose, intrinsics=k, t_world_camera=t_wc,
                                step=step, t_ns=t_ns, segmentation=seg))
            turn = float(rng.normal(0.0, 0.6))
            r = 0.5
            nx, ny = x + r * math.cos(yaw + turn), y + r * math.sin(yaw + turn)
            if not (x0 + 0.5 < nx < x1 - 0.5 and y0 + 0.5 < ny < y1 - 0.5):
                turn, r, nx, ny = math.pi, 0.0, x, y
            heading = math.remainder(yaw + turn, math.tau)  # a yaw in [-pi, pi], as a robot logs
            after = Pose(nx, ny, 0.0, heading)
            if step % 3 == 0:
                node = {"caption": f"I see a wall ({step}).", "embedded_text": f"wall {step}",
                        "id": len(nodes), "keywords": ["wall"],
                        "neighbors": [len(nodes) - 1] if nodes else [], "step": step,
                        "t_s": t_ns / 1e9, "target_likelihood": 0.5, "x": x, "y": y, "yaw": yaw}
                nodes.append(node)
                _put(w, topics.MEMORY, t_ns, {"kind": "node", "node": node, "step": step})
                _put(w, topics.VLM, t_ns, _vlm("caption", step, "Describe the image.",
                                              node["caption"]))
            if step % 5 == 0:
                _put(w, topics.MEMORY, t_ns, {"kind": "rebuild", "step": step,
                                             "tree": _tree(rooms, nodes, step)})
            cands = [{"endpoint_px": None, "endpoint_xy": [x, y], "explored": False, "id": 0,
                      "kind": "turn_around", "r": 0.0, "r_free": 0.0, "theta": math.pi}]
            for i, th in enumerate((-0.6, 0.0, 0.6), start=1):
                cands.append({"endpoint_px": [k.width / 2 + 40 * th, k.height * 0.6],
                              "endpoint_xy": [x + math.cos(yaw + th), y + math.sin(yaw + th)],
                              "explored": False, "id": i, "kind": "arrow", "r": 1.0,
                              "r_free": 1.5, "theta": th})
            _put(w, topics.VLM, t_ns, _vlm("exec", step, "Pick an arrow. " * 40,
                                          "Stage 5: go on.\n{\"action\": 2}"))
            _put(w, topics.VLM, t_ns, _vlm("stop", step, "Is the target here?",
                                          "Not in view.\n{\"done\": 0}"))
            near = nodes[-8:]
            ranked = [{"id": f"L3:{n['id']}", "key": 0.0, "level": 3, "score": 0.5, "sem": 0.5,
                       "spa": 0.5, "time": 1.0} for n in reversed(near)]
            action = {"r": r, "theta": turn, "type": "move" if r else "turn_around"}
            decision = {"action": action, "chosen": 2, "escape": None, "fallback": None,
                        "flags": [], "graph": None, "precision": {"active": False,
                                                                  "trigger": None},
                        "stop_reason": None, "stop_vote": 0}
            _put(w, topics.STEP, t_ns, {
                "step": step, "t_ns": t_ns, "pose": pose.to_dict(), "pose_after": after.to_dict(),
                "moved": r, "action": action, "candidates": cands, "chosen": 2,
                "collided": False, "camera_pose": t_wc.reshape(-1).tolist(),
                "decision": decision, "precision_mode": False, "stop_votes": [0],
                "retrieval": {"best": 0.5, "failed": False, "ranked": ranked, "expanded": []},
                "stuck": {"area_gain": None, "eta": None, "flag": False, "rho": None,
                          "rho_infinite": False, "score": None}})
            w.end_step()
            x, y, yaw = nx, ny, heading
        _put(w, topics.EPISODE, steps * 2_000_000_000, {
            "episode": 0, "final_pose": {"x": x, "y": y, "yaw": yaw, "z": 0.0},
            "found_object": None, "geodesic_distance": None, "house_seed": None,
            "interrupted": False, "path_length": 0.5 * steps, "spl": None, "steps": steps,
            "stop_reason": "max_steps", "success": None, "target": "plant"})
    return path


def _vlm(role: str, step: int, prompt: str, answer: str) -> dict[str, Any]:
    return {"answer": answer, "generation": {"max_output_tokens": 1024, "temperature": 1.0,
                                             "top_p": 0.8},
            "images": [], "key": _key(role, step), "latency_ms": None, "model": "oracle-gt-v1",
            "ordinal": 0, "origin": "oracle", "prompt": prompt, "role": role, "source": "oracle",
            "step": step, "tokens": {"input": 10, "output": 5}}


def _tree(rooms: list[dict[str, Any]], nodes: list[dict[str, Any]], step: int) -> dict[str, Any]:
    """A hierarchy bounded by the house: rooms as L1, 2 m cells holding nodes as L2."""
    out: list[dict[str, Any]] = []
    for r in rooms:
        out.append({"children": [], "hull": [[r["x0"], r["y0"]], [r["x1"], r["y0"]],
                                             [r["x1"], r["y1"]], [r["x0"], r["y1"]]],
                    "id": f"L1:{r['id']}", "keywords": [], "label": r["type"], "level": 1,
                    "step": step, "t_s": 0.0, "x": (r["x0"] + r["x1"]) / 2,
                    "y": (r["y0"] + r["y1"]) / 2})
    cells = sorted({(math.floor(n["x"] / 2), math.floor(n["y"] / 2)) for n in nodes})
    for i, (cx, cy) in enumerate(cells):
        out.append({"children": [], "hull": [[2 * cx, 2 * cy], [2 * cx + 2, 2 * cy],
                                             [2 * cx + 2, 2 * cy + 2], [2 * cx, 2 * cy + 2]],
                    "id": f"L2:{i}", "keywords": [], "label": "unknown", "level": 2,
                    "step": step, "t_s": 0.0, "x": 2 * cx + 1, "y": 2 * cy + 1})
    return {"built_at_step": step, "n_observations": len(nodes), "nodes": out, "root": "L0:0"}


def time_view(log: Path, rrd: Path) -> float:
    """Seconds of ``doraemon view LOG --save RRD`` as a user runs it (a fresh process)."""
    start = time.perf_counter()
    subprocess.run([sys.executable, "-m", "doraemon_replay.cli.main", "view", str(log), "--save",
                    str(rrd), "--force"], check=True, capture_output=True, cwd=ROOT)
    return time.perf_counter() - start


def run(steps: tuple[int, ...] = STEPS) -> dict[str, tuple[float, str]]:
    figures: dict[str, tuple[float, str]] = {}
    seconds: dict[int, float] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for n in steps:
            log = synthetic_log(Path(tmp) / f"walk{n}.mcap", n)
            rrd = Path(tmp) / f"walk{n}.rrd"
            seconds[n] = time_view(log, rrd)
            figures[f"view of a {n}-step log"] = (seconds[n], "s")
            figures[f"view .rrd bytes per step, {n} steps"] = (rrd.stat().st_size / n, "B")
    if 500 in seconds and 5000 in seconds:
        figures["view time 5000 steps / 500 steps"] = (seconds[5000] / seconds[500],
                                                        "ratio (< 10: linear)")
    return figures


if __name__ == "__main__":
    from bench.common import save

    save(run())
