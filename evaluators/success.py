"""Success and SPL judged offline, from what a log holds, by the simulator's own rule.

The recorder's verdict (``success`` and ``spl`` of the episode and subgoal
records) is a record of what happened live; eval judges again from the log:
the stop and the final pose of the step records, the goal instances of the
house spec in the metadata (every reachable instance for a category goal, the
one instance of a GOAT language or image goal), the geodesic distance from the
episode's (or the subgoal's) start pose, and the stop frame's visible objects
(``visible_objects``, or its segmentation when the eval's pixel threshold is
not the recorder's). The rule is :meth:`NavWorld.success_seen
<doraemon_replay.world.navworld.NavWorld.success_seen>`, the one the simulator
judges by, over the house rebuilt from its spec (no MuJoCo), so a change of
``success.*`` is evaluated on old logs without recording them again.

A log whose house is not in its metadata (a robot's) or comes from an MJCF
model keeps the recorder's verdict (``recomputed`` False).
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from doraemon_replay.config import Config
from doraemon_replay.errors import DoraemonError
from doraemon_replay.log.records import Metadata, PoseRecord, StepRecord
from doraemon_replay.numeric.metrics import spl
from doraemon_replay.types import Pose
from doraemon_replay.world.navworld import NavWorld, offline_world

Record = Mapping[str, Any]
SPL_TOLERANCE = 1e-9  # a logged SPL is our own float sums over the same numbers

_WORLDS: dict[str, NavWorld] = {}  # by house and the config sections a NavWorld reads
_MAX_WORLDS = 8


def world_of(meta: Metadata, config: Config) -> NavWorld | None:
    """The log's house's navigation facts from its spec, built once per house and config
    (the logs of one recording share both); None where the spec alone does not give them."""
    key = json.dumps([meta.house, dataclasses.asdict(config.sim),
                      dataclasses.asdict(config.success)], sort_keys=True)
    world = _WORLDS.get(key)
    if world is None:
        try:
            spec = meta.house_spec()
            if spec is None:
                return None
            world = offline_world(spec, config)
        except (DoraemonError, ValueError, TypeError, KeyError, AttributeError):
            # an MJCF house, or a spec that does not read (an edited log: doctor names it);
            # the recorder's verdict stands
            return None
        if len(_WORLDS) >= _MAX_WORLDS:
            _WORLDS.pop(next(iter(_WORLDS)))
        _WORLDS[key] = world
    return world


class JudgedStep(Protocol):
    """What the judge reads of a step (an :class:`evaluators.measures.EvalStep`)."""

    record: StepRecord

    @property
    def pose(self) -> PoseRecord: ...

    @property
    def pose_after(self) -> PoseRecord: ...

    def segmentation(self) -> np.ndarray | None: ...


@dataclass
class Leg:
    """The steps of one goal (the ObjectNav episode, or one GOAT subgoal) as they stream by:
    its start pose, path length, step count and last step (the stop, if it stopped)."""

    start: PoseRecord | None = None
    path_length: float = 0.0
    steps: int = 0
    last: JudgedStep | None = None
    end: PoseRecord | None = None  # the pose after its last step

    def add(self, step: JudgedStep) -> None:
        if self.start is None:
            self.start = step.pose
        self.path_length += float(step.record.moved or 0.0)
        self.steps += 1
        self.last = step
        self.end = step.pose_after


@dataclass(frozen=True)
class Verdict:
    """Eval's judgement of one goal."""

    index: int
    success: bool
    spl: float | None
    geodesic_distance: float | None
    found_object: int | None
    path_length: float
    steps: int

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


@dataclass(frozen=True)
class Goal:
    """What a goal is judged by: its kind, category and (instance goals) object ids."""

    kind: str
    category: str
    object_ids: tuple[int, ...] = field(default=())


def goals_of(meta: Metadata) -> list[Goal] | None:
    """The log's goals in order: a GOAT log's subgoals, an ObjectNav log's category; None
    for a log without a goal (a robot's)."""
    if meta.task_kind == "goat":
        tasks = meta.goat_tasks()
        return [Goal(t.kind, t.category, tuple(int(i) for i in t.object_ids))
                for t in tasks] or None
    task = meta.task_of()
    return [Goal("category", task.category)] if task is not None else None


def in_view(step: JudgedStep, least: int, listed_least: int | None
            ) -> Callable[[int], bool] | None:
    """Whether the step's frame shows an object over at least ``least`` pixels: the step's
    ``visible_objects`` when the recorder listed them at that threshold, else its
    segmentation (None: the log holds neither, the view rule cannot be judged)."""
    listed = step.record.visible_objects
    if listed is not None and least == listed_least:
        return frozenset(int(i) for i in listed).__contains__
    seg = step.segmentation()
    if seg is not None:
        return lambda oid: int(np.count_nonzero(seg == oid)) >= least
    if listed is not None:  # the list is all the log has: judged at the recorder's threshold
        return frozenset(int(i) for i in listed).__contains__
    return None


def judge(legs: Mapping[int, Leg], context: Record, config: Config) -> list[Verdict] | None:
    """Eval's verdict of every goal of the log (None where the log lacks what the rule
    needs: no house spec, no goal, a stop frame with no visible objects or segmentation)."""
    meta = Metadata.from_json(context) if isinstance(context, Mapping) else None
    if meta is None or meta.house is None:
        return None
    goals = goals_of(meta)
    if goals is None:
        return None
    world = world_of(meta, config)
    if world is None:
        return None
    logged = meta.logged_config()
    listed_least = logged.success.min_visible_pixels if logged is not None else None
    least = config.success.min_visible_pixels
    start = _xy(meta.start_pose())
    out: list[Verdict] = []
    for k, goal in enumerate(goals):
        leg = legs.get(k, Leg())
        here = _xy(leg.start) or start
        ids = _object_ids(world, goal)
        geo = None
        if here is not None:
            d, _ = world.distance_to_objects(here[0], here[1], ids)
            geo = d if np.isfinite(d) else None
        success, found = False, None
        last = leg.last
        action = last.record.action if last is not None else None
        if last is not None and action is not None and action.type == "stop":
            seen = in_view(last, least, listed_least)
            if seen is None:
                return None
            pose = last.pose_after
            success, found = world.success_seen(float(pose.x), float(pose.y), ids, seen)
        out.append(Verdict(k, success, spl(success, geo, leg.path_length), geo, found,
                           leg.path_length, leg.steps))
        start = _xy(leg.end) or here  # a subgoal with no steps starts where the body stands
    return out


def _xy(pose: PoseRecord | Pose | None) -> tuple[float, float] | None:
    return (float(pose.x), float(pose.y)) if pose is not None else None


def _object_ids(world: NavWorld, goal: Goal) -> list[int]:
    """A category goal: every reachable instance under this config (as the episode generator
    picks them); an instance goal: its one instance."""
    if goal.kind != "category" and goal.object_ids:
        return list(goal.object_ids)
    try:
        return world.goal_ids(goal.category)
    except DoraemonError:  # no reachable instance under this config: nothing to succeed at
        return []


def differs(ours: Any, logged: Any) -> bool:
    """Whether eval's value and the recorder's disagree (SPL within float noise agrees)."""
    if ours is None or logged is None:
        return (ours is None) != (logged is None)
    if isinstance(ours, bool) or isinstance(logged, bool):
        return bool(ours) != bool(logged)
    return abs(float(ours) - float(logged)) > SPL_TOLERANCE
