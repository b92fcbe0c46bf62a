"""Building a Rerun recording from a log (and, optionally, its replay or what-if).

One pass over the log feeds five stages, each in its own module: camera
(``camera/*``, ``world/camera``), map (the top-down ``map/*`` and the 3D
``world/*``), memory (``map/memory/*``, ``map/retrieval``), series
(``metrics/*``, from the evaluators' measures with the log's config) and text
(``vlm/*``, ``agent/*``, ``replay/*``, ``whatif/*``); a GOAT log adds a sixth, goals
(``goal/*``, ``map/goal``, ``map/retrieved/*``). Every stage's work and
output per step is bounded, so the time and the recording grow linearly
with the number of steps. Timelines: ``step`` and ``sim_time``.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from doraemon_replay.errors import UsageError
from doraemon_replay.files.outputs import atomic_output, check_outputs
from doraemon_replay.log import schema as topics
from doraemon_replay.log.reader import EpisodeLog
from doraemon_replay.log.subgoals import is_goat
from doraemon_replay.viz.analytics import analytics_off
from doraemon_replay.viz.blueprint import blueprint
from doraemon_replay.viz.bundles import step_bundles
from doraemon_replay.viz.camera import CameraStage
from doraemon_replay.viz.goals import GoalStage, goal_ids
from doraemon_replay.viz.map import MapStage
from doraemon_replay.viz.memory import MemoryStage
from doraemon_replay.viz.series import SeriesStage
from doraemon_replay.viz.text import TextStage

__all__ = ["blueprint", "build", "log_episode", "recordings_of", "rerun", "save_targets"]


def rerun() -> Any:
    try:
        import rerun as rr
    except ImportError:
        raise UsageError("the viewer needs rerun-sdk: pip install 'doraemon-replay[viz]'") from None
    return rr


def log_episode(rec: Any, path: Path, *, prefix: str = "", marks: dict[int, str] | None = None,
                whatif: list[dict[str, Any]] | None = None) -> int:
    """Log one episode under ``prefix``; returns the number of steps."""
    from evaluators.logs import log_config

    rr = rerun()
    p = prefix
    with EpisodeLog(path) as log:
        meta = log.meta
        house = meta.house
        series = SeriesStage(rr, rec, p, log_config(log), log.episode(), meta.to_json())
        camera = CameraStage(rr, rec, p)
        memory = MemoryStage(rr, rec, p)
        subgoals = GoalStage.of(rr, rec, p, log, memory, house)
        top = MapStage(rr, rec, p, house, set(log.goal_ids) if subgoals is None else goal_ids(log),
                       series.position_aori)
        text = TextStage(rr, rec, p, path, meta, log.source,
                         None if subgoals is None else len(subgoals.tasks))
        n = 0
        for b in step_bundles(log):
            rec.set_time("step", sequence=b.step)
            rec.set_time("sim_time", duration=b.t_ns / 1e9)
            series.step(b)  # first: the map draws the measure's own visit counts
            camera.step(b)
            top.step(b)
            memory.step(b)
            if subgoals is not None:
                subgoals.step(b)  # after memory: this step's new nodes are placed
            text.step(b, marks, whatif[b.step] if whatif is not None and 0 <= b.step < len(whatif)
                      else None)
            n += 1
        for stage in (series, camera, top, memory, text):
            stage.finish()
        if subgoals is not None:
            subgoals.finish()
        if marks:
            series.send_marks(sorted(marks), "replay/diverged")
            rec.log("replay/diverged", rr.SeriesLines(
                colors=[(120, 0, 160)], names=["replay diverged (0/1)"],
                interpolation_mode="StepAfter"), static=True)
    return n


def _last_step(path: Path) -> int | None:
    with EpisodeLog(path) as log:
        count = log.topics().get(topics.STEP, 0)
    return count - 1 if count else None


def _is_goat(path: Path) -> bool:
    with EpisodeLog(path) as log:
        return is_goat(log)


def save_targets(save: Path, recordings: int) -> list[Path]:
    """The .rrd file of each recording: SAVE itself for one, SAVE_0, SAVE_1, ... for several."""
    if recordings == 1:
        return [save]
    return [save.with_name(f"{save.stem}_{g}{save.suffix}") for g in range(recordings)]


def recordings_of(logs: Sequence[Path], *, compare: bool) -> list[list[Path]]:
    """The logs of each recording: one per log, or all in one side by side (``compare``)."""
    return [list(logs)] if compare else [[p] for p in logs]


@analytics_off()  # the SDK here and a viewer it spawns: no usage events leave the machine
def build(logs: Sequence[Path], *, save: Path | None, spawn: bool,
          marks: dict[str, dict[int, str]] | None = None,
          whatif: dict[str, list[dict[str, Any]]] | None = None,
          compare: bool = False, force: bool = False,
          inputs: Sequence[Path] = (), notebook: bool = False,
          size: tuple[int | None, int | None] = (None, None)) -> list[Path]:
    """One recording per log (or one side-by-side recording with ``compare``): saved to
    ``save``, sent to a spawned viewer, or with ``notebook`` shown in the notebook's output
    (Rerun's notebook widget, ``size`` its width and height in pixels).

    With ``save`` each recording is written through :func:`atomic_output` (staged, renamed
    when complete; an existing file only with ``force``; never over one of ``logs`` or
    ``inputs``; an OS error is one input-error line), so a failed write leaves no
    half-written .rrd under its final name.
    """
    rr = rerun()
    written = []
    groups = recordings_of(logs, compare=compare)
    targets: list[Path | None] = [None] * len(groups)
    if save is not None:  # every name is checked before the first is written
        named = save_targets(save, len(groups))
        check_outputs(named, force=force, inputs=[*logs, *inputs], flag="--save", atomic=True)
        targets = list(named)
    for group, target in zip(groups, targets, strict=True):
        if target is None:
            _record(rr, group, False, spawn=spawn, marks=marks, whatif=whatif, compare=compare,
                    notebook=notebook, size=size)
            continue
        data = _record(rr, group, True, spawn=False, marks=marks, whatif=whatif,
                       compare=compare)
        with atomic_output(target, force=force, inputs=[*logs, *inputs], flag="--save") as part:
            with part.open("wb") as fh:
                fh.write(data)
                fh.flush()
                os.fsync(fh.fileno())
        written.append(target)
    return written


def _record(rr: Any, group: list[Path], keep: bool, *, spawn: bool,
            marks: dict[str, dict[int, str]] | None,
            whatif: dict[str, list[dict[str, Any]]] | None, compare: bool,
            notebook: bool = False, size: tuple[int | None, int | None] = (None, None)) -> bytes:
    """One recording of ``group``: its .rrd bytes (``keep``), or sent to a spawned viewer.

    The bytes are streamed into memory and written by the caller, not by Rerun's file sink:
    that one reports a failed write (a full disk) with lines of its own on standard error,
    and its flush can then wait forever.
    """
    prefixes = [f"{chr(65 + i)}/" for i in range(len(group))] if compare else [""]
    rec = rr.RecordingStream("doraemon-replay", recording_id=group[0].stem)
    group_marks = [k for path in group for k in (marks or {}).get(str(path), {})]
    first = min(group_marks) if group_marks else None
    bp = blueprint(prefixes, first_divergence=first,
                   last_step=_last_step(group[-1]) if first is not None else None,
                   goat=any(_is_goat(path) for path in group))
    stream = None
    if keep:
        stream = rec.binary_stream()
        # What save(default_blueprint=...) writes: the default, not forced active.
        rec.send_blueprint(bp, make_active=False, make_default=True)
    elif spawn:
        rec.spawn(default_blueprint=bp)
    elif notebook:
        rec.notebook_show(width=size[0], height=size[1], blueprint=bp)
    data = b""
    try:
        for path, prefix in zip(group, prefixes, strict=True):
            log_episode(rec, path, prefix=prefix, marks=(marks or {}).get(str(path)),
                        whatif=(whatif or {}).get(str(path)))
        rec.flush()
        if stream is not None:
            data = stream.read(flush=True) or b""
    finally:
        if not notebook:  # the notebook widget keeps reading from the recording
            rec.disconnect()
    if stream is not None:
        data += stream.read(flush=True) or b""
    return data
