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

import math
from pathlib import Path
from typing import Any

import numpy as np

from doraemon_replay.config import Config
from doraemon_replay.errors import InputError
from doraemon_replay.log.records import (
    CameraSpec,
    EpisodeRecord,
    GoatTask,
    Metadata,
    PoseRecord,
    StepRecord,
    SubgoalRecord,
    TaskSpec,
    VlmRecord,
    step_record,
    write_decision,
)
from doraemon_replay.log.schema import SUBGOAL_IMAGE
from doraemon_replay.log.writer import LogWriter
from doraemon_replay.numeric.quantize import depth_to_mm
from doraemon_replay.types import CameraIntrinsics, Decision, Observation, Pose, Task


class LiveRecorder:
    def __init__(self, path: str | Path, *, task: str | None, robot: dict[str, Any],
                 intrinsics: CameraIntrinsics | None = None, config: Config | None = None,
                 vlm: dict[str, Any] | None = None, embedder: str = "none",
                 overwrite: bool = False, subgoals: list[dict[str, Any]] | None = None) -> None:
        """``subgoals`` (a GOAT run: ``[{"kind", "text"}, ...]``, kinds ``category``,
        ``language``, ``image``) goes to the metadata; mark each with :meth:`start_subgoal`
        and :meth:`end_subgoal`."""
        self.config = config or Config()
        meta = Metadata.of(source="robot", config=self.config,
                           task=TaskSpec.of(task), robot=dict(robot), vlm=vlm,
                           embedder=embedder,
                           camera=CameraSpec.of(intrinsics) if intrinsics else None)
        self.subgoals = [dict(g) for g in subgoals or []]
        for g in self.subgoals:
            if g.get("kind") not in ("category", "language", "image") or not g.get("text"):
                raise InputError(f"a subgoal needs a kind (category, language or image) and a "
                                 f"text, got {g!r}")
        if self.subgoals:
            meta = meta.with_(task_kind="goat", tasks=[GoatTask(
                kind=g["kind"], index=k, category=g.get("category", ""), text=g["text"],
                task=TaskSpec.of(Task(g.get("category", ""), g["text"])))
                for k, g in enumerate(self.subgoals)])
        self._subgoal: dict[str, Any] | None = None
        self._closing: dict[str, Any] | None = None  # ended, waiting for its last step's move
        self._subgoal_index = -1
        self.path = Path(path)
        self._writer = LogWriter(self.path, meta, overwrite=overwrite)
        self._intrinsics = intrinsics
        self._t0: int | None = None
        self._t = 0
        self._pending: StepRecord | None = None
        self._last_pose: Pose | None = None
        self._path = 0.0
        self._steps = 0
        self._closed = False
        self.task = task

    def vlm_sink(self, record: VlmRecord) -> None:
        """Give this to ``CachedVlm(sink=...)``: answers are logged as they come."""
        self._writer.record(self._t, record)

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
        if decision is not None:
            write_decision(self._writer, t, decision)
        self._pending = step_record(
            step=self._steps, t_ns=t, pose=pose, decision=decision, t_world_camera=t_wc,
            subgoal=self._subgoal_index if self.subgoals else None)
        self._last_pose = pose
        self._steps += 1
        self._writer.end_step()

    def start_subgoal(self, index: int, *, image: np.ndarray | None = None) -> None:
        """The next subgoal of the ``subgoals`` given begins with the next step; ``image``
        (an image goal's RGB frame) goes to ``/doraemon/subgoal/image``."""
        if not 0 <= index < len(self.subgoals) or index != self._subgoal_index + 1:
            raise InputError(f"start_subgoal({index}): the next subgoal is "
                             f"{self._subgoal_index + 1} of {len(self.subgoals)}")
        if self._subgoal is not None:
            self.end_subgoal(outcome="max_steps")
        self._subgoal_index = index
        # The path so far includes the previous step's move only once it is known.
        self._subgoal = {"index": index, "start_step": self._steps,
                         "path": None if self._pending is not None else self._path}
        if image is not None:
            self._writer.image(SUBGOAL_IMAGE, self._t, np.asarray(image, dtype=np.uint8))

    def end_subgoal(self, *, success: bool | None = None, outcome: str = "agent_stop") -> None:
        """The current subgoal is over (``success`` as the robot's own judge says; null when
        nobody knows)."""
        if self._subgoal is None:
            raise InputError("end_subgoal() without start_subgoal()")
        self._subgoal.update({"end_step": self._steps, "outcome": outcome, "success": success})
        self._closing, self._subgoal = self._subgoal, None
        if self._pending is None:  # else: written after its last step, whose move is pending
            self._write_subgoal()

    def _write_subgoal(self) -> None:
        sub, self._closing = self._closing, None
        assert sub is not None
        goal = self.subgoals[sub["index"]]
        self._writer.record(self._t, SubgoalRecord(
            index=sub["index"], kind=goal["kind"], goal=goal["text"],
            category=goal.get("category", ""), object_ids=[], start_step=sub["start_step"],
            end_step=sub["end_step"], steps=sub["end_step"] - sub["start_step"],
            geodesic_distance=None, path_length=self._path - sub["path"],
            outcome=sub["outcome"], success=sub["success"], spl=None))

    def _flush_pending(self, after: Pose | None, moved: float | None) -> None:
        """Write the pending step with what happened after it (``None``: not known)."""
        assert self._pending is not None and self._last_pose is not None
        step = self._pending
        dist = moved
        if dist is None and after is not None:
            dist = math.hypot(after.x - self._last_pose.x, after.y - self._last_pose.y)
        step.pose_after = PoseRecord.of(after) if after is not None else None
        step.moved = float(dist) if dist is not None else None
        self._path += float(dist or 0.0)
        self._writer.record(step.t_ns, step)
        self._pending = None
        if self._closing is not None:
            self._write_subgoal()
        if self._subgoal is not None and self._subgoal["path"] is None:
            self._subgoal["path"] = self._path

    def close(self, *, success: bool | None = None, stop_reason: str = "closed",
              final_pose: Pose | None = None, moved: float | None = None) -> None:
        """Finish the log. ``final_pose`` and ``moved`` are what the last step did (where the
        robot ended up, how far it went); without them that step's outcome is recorded as
        unknown, not guessed."""
        if self._closed:
            return
        self._closed = True
        if self._subgoal is not None:
            self.end_subgoal(outcome=stop_reason)
        if self._pending is not None and self._last_pose is not None:
            self._flush_pending(final_pose, moved)
        last = final_pose or self._last_pose
        self._writer.record(self._t, EpisodeRecord(
            success=success, spl=None, path_length=self._path, geodesic_distance=None,
            steps=self._steps, stop_reason=stop_reason, target=self.task,
            final_pose=PoseRecord.of(last) if last else None, found_object=None,
            interrupted=stop_reason == "interrupted"))
        self._writer.close()

    def __enter__(self) -> LiveRecorder:
        return self

    def __exit__(self, exc_type: object, *exc: object) -> None:
        self.close(stop_reason="interrupted" if exc_type is KeyboardInterrupt else
                   "error" if exc_type is not None else "closed")
