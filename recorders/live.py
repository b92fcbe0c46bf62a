"""A small recording API for a robot's own control loop: the same log format and crash
safety as the sim recorder.

Example:

    from recorders.live import LiveRecorder

    with LiveRecorder("run.mcap", task="chair", robot={"name": "tb4"},
                      intrinsics=intrinsics) as rec:
        while running:
            obs = my_camera_frame()            # a doraemon_replay.types.Observation
            decision = agent.step(obs, task)   # or None if another planner drives
            rec.record_step(obs, decision=decision, moved=odometry_distance_since_last)
            send_to_robot(decision.action)

Each step's frame is written and flushed at once; its step record follows
when the next pose arrives (it holds ``pose_after``) or on close, where the
last step's outcome is what the caller reports (``close(final_pose=...,
moved=...)``) or, unreported, recorded as unknown (null), never invented. The
log is written as ``NAME.mcap.partial`` and renamed when closed, so a killed
process leaves every step but the last recoverable with ``doraemon doctor
NAME.mcap.partial --recover OUT.mcap``, and an existing log is never
overwritten unless ``overwrite=True``. Times are the robot's own clock, relative to the
first step. VLM records of the agent's cache reach the log through
:meth:`vlm_sink`.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from doraemon_replay import __version__
from doraemon_replay.agent.decision import Decision
from doraemon_replay.config import Config
from doraemon_replay.errors import InputError
from doraemon_replay.log.schema import EPISODE, MEMORY, SCHEMA_VERSION, STEP, VLM
from doraemon_replay.log.writer import LogWriter
from doraemon_replay.quantize import depth_to_mm
from doraemon_replay.types import CameraIntrinsics, Observation, Pose


class LiveRecorder:
    def __init__(self, path: str | Path, *, task: str | None, robot: dict[str, Any],
                 intrinsics: CameraIntrinsics | None = None, config: Config | None = None,
                 vlm: dict[str, Any] | None = None, embedder: str = "none",
                 overwrite: bool = False) -> None:
        self.config = config or Config()
        meta = {"schema_version": SCHEMA_VERSION, "toolkit_version": __version__,
                "source": "robot", "config": self.config.to_json(),
                "config_hash": self.config.hash(), "preset": self.config.preset,
                "task": json.dumps({"category": task, "instruction": None}),
                "robot": json.dumps(robot, sort_keys=True), "vlm": json.dumps(vlm),
                "embedder": embedder,
                "camera": json.dumps(intrinsics.to_dict() if intrinsics else None)}
        self.path = Path(path)
        self._writer = LogWriter(self.path, meta, overwrite=overwrite)
        self._intrinsics = intrinsics
        self._t0: int | None = None
        self._t = 0
        self._pending: dict[str, Any] | None = None
        self._last_pose: Pose | None = None
        self._path = 0.0
        self._steps = 0
        self._closed = False
        self.task = task

    def vlm_sink(self, record: dict[str, Any]) -> None:
        """Give this to ``CachedVlm(sink=...)``: answers are logged as they come."""
        self._writer.json(VLM, self._t, record)

    def record_step(self, obs: Observation | None = None, *, pose: Pose | None = None,
                    decision: Decision | None = None, t_ns: int | None = None,
                    moved: float | None = None) -> None:
        """One step: the frame (if any) the decision was made on, the pose, the decision."""
        pose = pose or (obs.pose if obs is not None else None)
        if pose is None:
            raise InputError("record_step needs an observation or a pose")
        stamp = t_ns if t_ns is not None else (obs.t_ns if obs is not None else None)
        if stamp is None:
            raise InputError("record_step needs the robot's time (t_ns) when there is no frame")
        if self._t0 is None:
            self._t0 = int(stamp)
        t = int(stamp) - self._t0
        if t < self._t:
            raise InputError(f"step times must not go back ({t} ns after {self._t} ns)")
        self._t = t
        if self._pending is not None:
            self._flush_pending(pose, moved)
        rgb = obs.rgb if obs is not None else None
        depth = depth_to_mm(obs.depth) if obs is not None and obs.depth is not None else None
        t_wc = obs.t_world_camera if obs is not None else None
        self._writer.robot_frame(t, pose, rgb=rgb, depth_mm=depth,
                                 intrinsics=obs.intrinsics if obs is not None else self._intrinsics,
                                 t_world_camera=t_wc)
        d = decision.as_logged() if decision is not None else None
        if decision is not None and decision.memory_added:
            node = decision.memory_added
            self._writer.json(MEMORY, t, {"kind": "node", "step": self._steps, "node": {
                k: v for k, v in node.items() if k != "embedding"}})
            self._writer.embedding(t, int(node["id"]), np.asarray(node["embedding"], np.float32),
                                   str(node.get("embedded_text", node.get("caption", ""))))
        if decision is not None and decision.rebuild:
            self._writer.json(MEMORY, t, {"kind": "rebuild", "step": self._steps,
                                          "tree": decision.rebuild})
        self._pending = {
            "step": self._steps, "t_ns": t, "pose": pose.to_dict(), "pose_after": None,
            "moved": None, "collided": None, "action": d["action"] if d else None,
            "candidates": d["candidates"] if d else None, "chosen": d["chosen"] if d else None,
            "stop_votes": d["stop_votes"] if d else None,
            "precision_mode": bool(d["precision"]["active"]) if d else None,
            "stuck": d["stuck"] if d else None, "retrieval": d["retrieval"] if d else None,
            "camera_pose": [float(v) for v in t_wc.reshape(-1)] if t_wc is not None else None,
            "visible_objects": None, "decision": d}
        self._last_pose = pose
        self._steps += 1
        self._writer.end_step()

    def _flush_pending(self, after: Pose | None, moved: float | None) -> None:
        """Write the pending step with what happened after it (``None``: not known)."""
        assert self._pending is not None and self._last_pose is not None
        step = self._pending
        dist = moved
        if dist is None and after is not None:
            dist = math.hypot(after.x - self._last_pose.x, after.y - self._last_pose.y)
        step["pose_after"] = after.to_dict() if after is not None else None
        step["moved"] = float(dist) if dist is not None else None
        self._path += float(dist or 0.0)
        self._writer.json(STEP, step["t_ns"], step)
        self._pending = None

    def close(self, *, success: bool | None = None, stop_reason: str = "closed",
              final_pose: Pose | None = None, moved: float | None = None) -> None:
        """Finish the log. ``final_pose`` and ``moved`` are what the last step did (where the
        robot ended up, how far it went); without them that step's outcome is recorded as
        unknown, not guessed."""
        if self._closed:
            return
        self._closed = True
        if self._pending is not None and self._last_pose is not None:
            self._flush_pending(final_pose, moved)
        last = final_pose or self._last_pose
        self._writer.json(EPISODE, self._t, {
            "success": success, "spl": None, "path_length": self._path, "geodesic_distance": None,
            "steps": self._steps, "stop_reason": stop_reason, "target": self.task,
            "final_pose": last.to_dict() if last else None,
            "found_object": None, "interrupted": stop_reason == "interrupted"})
        self._writer.close()

    def __enter__(self) -> LiveRecorder:
        return self

    def __exit__(self, exc_type: object, *exc: object) -> None:
        self.close(stop_reason="interrupted" if exc_type is KeyboardInterrupt else
                   "error" if exc_type is not None else "closed")
