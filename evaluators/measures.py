"""Measures in habitat-lab's style: ``reset`` / ``update(step)`` / ``result``.

Each measure reads one :class:`EvalStep` at a time (the log's step record,
the VLM and memory records written with it, and, decoded only when a measure
asks, the depth and segmentation images), names the measures it depends on,
and runs in dependency order. The formulas are the shared core's
(``doraemon_replay.numeric.metrics``), so evaluators never import the agent or the
simulator and run on sim, replayed and robot logs alike. A value that does
not apply (SPL of a robot log without a goal) is ``None``.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections import Counter
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from doraemon_replay.config import Config
from doraemon_replay.log.records import (
    EpisodeRecord,
    MemoryRecord,
    Metadata,
    PoseRecord,
    StepRecord,
    VlmRecord,
)
from doraemon_replay.numeric.metrics import (
    AoriPaper,
    AoriPosition,
    StuckDetector,
    discrete_steps,
    spl,
    visible_keys,
)
from doraemon_replay.types import Pose
from evaluators.success import Leg, differs, judge

Record = Mapping[str, Any]


@dataclass
class EvalStep:
    """One step as the evaluators see it; images are decoded on first use."""

    record: StepRecord
    vlm: Sequence[VlmRecord] = field(default_factory=list)
    memory: Sequence[MemoryRecord] = field(default_factory=list)
    _depth: Callable[[], np.ndarray | None] | None = None
    _segmentation: Callable[[], np.ndarray | None] | None = None
    intrinsics: np.ndarray | None = None  # 3x3 K
    _depth_mm: Callable[[], np.ndarray | None] | None = None  # as logged: uint16 millimetres

    def depth(self) -> np.ndarray | None:
        return self._depth() if self._depth else None

    def depth_mm(self) -> np.ndarray | None:
        """Depth as the log stores it (``uint16`` mm); converted from :meth:`depth` if absent."""
        if self._depth_mm is not None:
            return self._depth_mm()
        return self.depth()

    def segmentation(self) -> np.ndarray | None:
        return self._segmentation() if self._segmentation else None

    @property
    def pose(self) -> PoseRecord:
        return self.record.pose

    @property
    def pose_after(self) -> PoseRecord:
        return self.record.pose_after or self.record.pose


def as_steps(records: Iterable[StepRecord | Record]) -> Iterable[EvalStep]:
    """Plain step records (no images) as evaluation steps; a decoded dict is read (and
    checked) as a step record."""
    for r in records:
        yield EvalStep(r if isinstance(r, StepRecord) else StepRecord.from_json(r))


class Measure(ABC):
    name: ClassVar[str]
    depends_on: ClassVar[tuple[str, ...]] = ()
    needs: ClassVar[frozenset[str]] = frozenset()  # "depth", "segmentation"

    def __init__(self, config: Config) -> None:
        self.config = config

    def reset(self, episode: EpisodeRecord | None, context: Record) -> None:
        """``episode`` is the /doraemon/episode record; ``context`` the log's metadata."""
        self.episode = episode
        self.context = context

    def update(self, step: EvalStep, results: Mapping[str, Any]) -> None:  # noqa: B027
        """Fold in one step; measures that only read the episode record keep this no-op."""

    @abstractmethod
    def result(self, results: Mapping[str, Any]) -> Any:
        """The measure's value for the episode."""

    def extras(self) -> dict[str, Any]:
        """Per-step series and other by-products, for plots (default: none)."""
        return {}

    def step_values(self) -> dict[str, float | None]:
        """This step's values of the measure's per-step series, read after ``update``.

        For views that follow an episode step by step (``doraemon view``); measures
        without a per-step series return nothing.
        """
        return {}


class PathLength(Measure):
    name = "path_length"

    def reset(self, episode: EpisodeRecord | None, context: Record) -> None:
        super().reset(episode, context)
        self.total = 0.0

    def update(self, step: EvalStep, results: Mapping[str, Any]) -> None:
        self.total += float(step.record.moved or 0.0)

    def result(self, results: Mapping[str, Any]) -> float:
        return self.total


class Steps(Measure):
    name = "steps"

    def reset(self, episode: EpisodeRecord | None, context: Record) -> None:
        super().reset(episode, context)
        self.count = 0

    def update(self, step: EvalStep, results: Mapping[str, Any]) -> None:
        self.count += 1

    def result(self, results: Mapping[str, Any]) -> int:
        return self.count


class NetDisplacement(Measure):
    name = "net_displacement"

    def reset(self, episode: EpisodeRecord | None, context: Record) -> None:
        super().reset(episode, context)
        self.first: PoseRecord | None = None
        self.last: PoseRecord | None = None

    def update(self, step: EvalStep, results: Mapping[str, Any]) -> None:
        self.first = self.first or step.pose
        self.last = step.pose_after

    def result(self, results: Mapping[str, Any]) -> float | None:
        if self.first is None or self.last is None:
            return None
        return math.hypot(float(self.last.x) - float(self.first.x),
                          float(self.last.y) - float(self.first.y))


class DiscreteSteps(Measure):
    """Each polar action as discrete-action steps (delta_theta 30 deg; 25 reproduces the paper)."""

    name = "discrete_steps"

    def reset(self, episode: EpisodeRecord | None, context: Record) -> None:
        super().reset(episode, context)
        self.count = 0
        self.seen = False

    def update(self, step: EvalStep, results: Mapping[str, Any]) -> None:
        action = step.record.action
        if action is None:
            return
        self.seen = True
        self.count += discrete_steps(str(action.type), float(action.r), float(action.theta),
                                     forward_step=self.config.steps.forward_step,
                                     delta_theta_deg=self.config.steps.delta_theta_deg)

    def result(self, results: Mapping[str, Any]) -> int | None:
        return self.count if self.seen else None


class Success(Measure):
    """Success judged from the log (:mod:`evaluators.success`): the stop, the final pose,
    the house spec's goal instances and the stop frame, by the simulator's rule under this
    config's ``success.*``; a GOAT log succeeds when every subgoal does. A log that lacks
    what the rule needs (no house spec: a robot's) keeps the recorder's verdict, and one
    without a goal none. ``success_detail`` holds the per-goal verdicts, the recorder's
    values and whether they disagree."""

    name = "success"
    # No ``needs``: a stop frame's listed visible objects are enough unless the pixel
    # threshold differs from the recorder's, and then the segmentation is read where the
    # evaluation decodes it (eval's full pass does, for the first-visible step).

    def reset(self, episode: EpisodeRecord | None, context: Record) -> None:
        super().reset(episode, context)
        self.legs: dict[int, Leg] = {}
        self.detail: dict[str, Any] = {}

    def update(self, step: EvalStep, results: Mapping[str, Any]) -> None:
        k = int(step.record.subgoal or 0)
        self.legs.setdefault(k, Leg()).add(step)

    def result(self, results: Mapping[str, Any]) -> bool | None:
        ep = self.episode
        goat = ep is not None and ep.task_kind == "goat"
        verdicts = judge(self.legs, self.context, self.config)
        logged_success = None if ep is None or ep.success is None else bool(ep.success)
        logged_spl = None if ep is None else ep.spl
        self.detail = {"recomputed": verdicts is not None, "success_logged": logged_success,
                       "spl_logged": logged_spl, "goals": None, "success_rate": None,
                       "spl": None, "geodesic_distance": None, "differs": None}
        if verdicts is None:
            return logged_success
        d = self.detail
        d["goals"] = [v.to_dict() for v in verdicts]
        success = bool(verdicts) and all(v.success for v in verdicts)
        if goat:  # GOAT's SR and SPL: the means over the subgoals
            d["success_rate"] = float(np.mean([v.success for v in verdicts]))
            d["spl"] = float(np.mean([v.spl or 0.0 for v in verdicts]))
            d["geodesic_distance"] = verdicts[0].geodesic_distance
        else:
            d["spl"], d["geodesic_distance"] = verdicts[0].spl, verdicts[0].geodesic_distance
        if goat and ep is not None:  # its record holds the rate, not one success
            d["success_logged"] = ep.subgoal_success_rate
            d["differs"] = (differs(d["success_rate"], d["success_logged"])
                            or differs(d["spl"], logged_spl))
        elif ep is not None:
            d["differs"] = differs(success, logged_success) or differs(d["spl"], logged_spl)
        # A log cut before its end (no episode record) has no outcome; its finished goals'
        # verdicts stay in the detail (a GOAT log's subgoal rows).
        return success if ep is not None else None

    def extras(self) -> dict[str, Any]:
        return {"success_detail": self.detail}


class Spl(Measure):
    """SPL from eval's success and the geodesic distance from the start pose (recomputed
    with the success, or the recorder's where the success is the recorder's)."""

    name = "spl"
    depends_on = ("success", "path_length")

    def result(self, results: Mapping[str, Any]) -> float | None:
        detail = results.get("success_detail") or {}
        if results["success"] is None:
            return None
        if detail.get("recomputed"):
            spl_: float | None = detail["spl"]
            return spl_
        if self.episode is None:
            return None
        geo = self.episode.geodesic_distance
        return spl(bool(results["success"]), None if geo is None else float(geo),
                   float(results["path_length"]))


class AoriPositionMeasure(Measure):
    """The authors' code's AORI over a disk around the position (odometry is enough)."""

    name = "aori_position"

    def reset(self, episode: EpisodeRecord | None, context: Record) -> None:
        super().reset(episode, context)
        a = self.config.aori
        self.acc = AoriPosition(grid=a.position_grid, radius=a.position_radius, w_c=a.w_c,
                                w_d=a.w_d)
        self.series: list[float] = []

    def update(self, step: EvalStep, results: Mapping[str, Any]) -> None:
        p = step.pose_after
        self.series.append(self.acc.update(float(p.x), float(p.y)))

    def result(self, results: Mapping[str, Any]) -> float | None:
        return self.series[-1] if self.series else None

    def extras(self) -> dict[str, Any]:
        return {"aori_position_series": list(self.series)}

    def step_values(self) -> dict[str, float | None]:
        return {"aori_position": self.series[-1] if self.series else None}


class AoriPaperMeasure(Measure):
    """The paper's AORI over the camera's visible region (needs depth, intrinsics, camera pose)."""

    name = "aori_paper"
    needs = frozenset({"depth"})

    def reset(self, episode: EpisodeRecord | None, context: Record) -> None:
        super().reset(episode, context)
        a = self.config.aori
        self.acc = AoriPaper(grid=a.grid, explore_threshold=a.explore_threshold,
                             density_eta=a.density_eta, map_size_m=a.map_size_m, w_c=a.w_c,
                             w_d=a.w_d)
        self.series: list[float] = []
        self.missing = False
        self.current: float | None = None

    def update(self, step: EvalStep, results: Mapping[str, Any]) -> None:
        self.current = None
        depth = step.depth_mm()  # only the sampled pixels are converted to metres
        cam = step.record.camera_pose
        if depth is None or cam is None or step.intrinsics is None:
            self.missing = True
            return
        a = self.config.aori
        keys = visible_keys(depth, step.intrinsics, np.asarray(cam, np.float64).reshape(4, 4),
                            grid=a.grid, stride=a.pixel_stride, max_depth=a.max_depth)
        self.current = self.acc.update_keys(keys)
        self.series.append(self.current)

    def result(self, results: Mapping[str, Any]) -> float | None:
        return None if self.missing or not self.series else self.series[-1]

    def extras(self) -> dict[str, Any]:
        return {"aori_paper_series": None if self.missing else list(self.series)}

    def step_values(self) -> dict[str, float | None]:
        return {"aori_paper": self.current}


class StuckAnalysis(Measure):
    """Per-step eta, rho, score and flag of the agent's own stuck detector
    (:class:`~doraemon_replay.numeric.metrics.StuckDetector`, with the config's unit and rule) fed
    the logged poses, restarted where the log shows the agent's escape or a pose jump (as
    the agent restarts it); stuck spells."""

    name = "stuck"

    def reset(self, episode: EpisodeRecord | None, context: Record) -> None:
        super().reset(episode, context)
        self.xy: list[tuple[float, float]] = []
        self.path: list[tuple[float, float]] = []
        self.scores: list[float | None] = []
        self.eta: list[float | None] = []
        self.rho: list[float | None] = []
        self.flags: list[bool] = []
        self.escapes: list[bool] = []
        self.detector = StuckDetector(self.config.stuck)

    def update(self, step: EvalStep, results: Mapping[str, Any]) -> None:
        p = step.pose
        self.xy.append((float(p.x), float(p.y)))
        if not self.path:
            self.path.append(self.xy[-1])
        after = step.pose_after
        self.path.append((float(after.x), float(after.y)))
        action = step.record.action
        escape = action is not None and action.type == "escape"
        self.escapes.append(escape)
        decision = step.record.decision
        if decision is not None and "pose_jump" in (decision.flags or ()):
            self.detector.restart()  # the agent restarts it before this step's update
        node = bool(decision is not None and decision.memory_added) or any(
            m.kind == "node" for m in step.memory)
        state = self.detector.update(Pose(float(p.x), float(p.y), 0.0, float(p.yaw)),
                                     node_added=node)
        if escape:
            self.detector.restart()  # the agent escaped: its detector started over
        self.scores.append(state.score)
        self.eta.append(state.eta)
        self.rho.append(state.rho)
        self.flags.append(state.flag)

    def result(self, results: Mapping[str, Any]) -> dict[str, Any]:
        s = self.config.stuck
        flags = list(self.flags)
        spells = []
        k = 0
        while k < len(flags):
            if not flags[k]:
                k += 1
                continue
            start = k
            while k < len(flags) and flags[k]:
                k += 1
            end = k - 1
            escape = any(self.escapes[start:min(len(self.escapes), end + 2)])
            after = self.xy[end:min(len(self.xy), end + s.window + 1)]
            progress = (math.hypot(after[-1][0] - after[0][0], after[-1][1] - after[0][1]) > 0.5
                        if len(after) > 1 else None)
            spells.append({"start": start, "end": end, "escape": escape, "progress": progress})
        return {"scores": self.scores, "eta": self.eta, "rho": self.rho, "flags": flags,
                "spells": spells}

    def extras(self) -> dict[str, Any]:
        return {"path_xy": list(self.path)}

    def step_values(self) -> dict[str, float | None]:
        if not self.scores:
            return {"stuck_score": None, "eta": None, "rho": None}
        return {"stuck_score": self.scores[-1], "eta": self.eta[-1], "rho": self.rho[-1]}


class VlmAccounting(Measure):
    name = "vlm"

    def reset(self, episode: EpisodeRecord | None, context: Record) -> None:
        super().reset(episode, context)
        self.calls: Counter[str] = Counter()
        self.sources: Counter[str] = Counter()
        self.tokens_in = self.tokens_out = 0
        self.latency: list[float] = []
        self.injected: Counter[str] = Counter()

    def update(self, step: EvalStep, results: Mapping[str, Any]) -> None:
        for r in step.vlm:
            self.calls[str(r.role)] += 1
            self.sources[str(r.source)] += 1
            for e in r.injected:
                self.injected[str(e.kind)] += 1
            self.tokens_in += int(r.tokens.input)
            self.tokens_out += int(r.tokens.output)
            if r.latency_ms is not None:
                self.latency.append(float(r.latency_ms))

    def result(self, results: Mapping[str, Any]) -> dict[str, Any]:
        v = self.config.vlm
        cost = (self.tokens_in * v.price_in_per_mtok + self.tokens_out * v.price_out_per_mtok) / 1e6
        return {"calls": dict(sorted(self.calls.items())), "total": sum(self.calls.values()),
                "cache_hits": self.sources.get("cache", 0), "live": self.sources.get("live", 0),
                "oracle": self.sources.get("oracle", 0), "standin": self.sources.get("standin", 0),
                "injected": dict(sorted(self.injected.items())), "tokens_in": self.tokens_in,
                "tokens_out": self.tokens_out, "cost_estimate": cost,
                "latency_ms_mean": float(np.mean(self.latency)) if self.latency else None}


class RetrievalStats(Measure):
    """How often retrieval found nodes above its threshold, and how often the chosen arrow
    pointed toward (within 45 degrees of) the best-ranked node at least 0.5 m away."""

    name = "retrieval"

    def reset(self, episode: EpisodeRecord | None, context: Record) -> None:
        super().reset(episode, context)
        self.nodes: dict[str, tuple[float, float]] = {}
        self.asked = self.found = self.followed = self.followable = 0

    def update(self, step: EvalStep, results: Mapping[str, Any]) -> None:
        for m in step.memory:
            if m.kind == "node" and m.node is not None:
                n = m.node
                self.nodes[f"L3:{n.id}"] = (float(n.x), float(n.y))
        r = step.record.retrieval
        if r is None:
            return
        self.asked += 1
        if r.failed or not r.ranked:
            return
        self.found += 1
        chosen = step.record.chosen
        cands = {c.id: c for c in step.record.candidates or []}
        pose = step.pose
        if chosen not in cands or cands[chosen].kind != "arrow":
            return
        # The best-ranked node not underfoot: a node the agent stands on gives no direction.
        top = next((xy for s in r.ranked if (xy := self.nodes.get(s.id)) is not None
                    and math.hypot(xy[0] - float(pose.x), xy[1] - float(pose.y)) >= 0.5),
                   None)
        if top is None:
            return
        self.followable += 1
        to_node = math.atan2(top[1] - float(pose.y), top[0] - float(pose.x))
        heading = float(pose.yaw) + float(cands[chosen].theta)
        diff = abs((heading - to_node + math.pi) % (2 * math.pi) - math.pi)
        self.followed += diff <= math.radians(45)

    def result(self, results: Mapping[str, Any]) -> dict[str, Any]:
        return {"asked": self.asked,
                "found_rate": self.found / self.asked if self.asked else None,
                "followed_rate": self.followed / self.followable if self.followable else None}


class FirstTargetVisible(Measure):
    """The first step whose logged segmentation shows a goal object over at least
    ``success.min_visible_pixels`` pixels, the success check's rule (sim logs only)."""

    name = "first_target_visible_step"
    needs = frozenset({"segmentation"})

    def reset(self, episode: EpisodeRecord | None, context: Record) -> None:
        super().reset(episode, context)
        self.goals = set(Metadata.from_json(context).goal_ids()) \
            if isinstance(context, Mapping) else set()
        self.first: int | None = None
        self.available = bool(self.goals)

    def update(self, step: EvalStep, results: Mapping[str, Any]) -> None:
        if self.first is not None or not self.goals:
            return
        listed = step.record.visible_objects
        if listed is not None:  # the recorder listed them: no image to decode
            if self.goals & set(listed):
                self.first = int(step.record.step)
            return
        seg = step.segmentation()
        if seg is None:
            self.available = False
            return
        ids, counts = np.unique(seg, return_counts=True)
        least = self.config.success.min_visible_pixels  # the success check's visibility rule
        if any(int(i) in self.goals and int(c) >= least for i, c in zip(ids, counts, strict=True)):
            self.first = int(step.record.step)

    def result(self, results: Mapping[str, Any]) -> int | None:
        return self.first if self.available else None


DEFAULT_MEASURES: tuple[type[Measure], ...] = (
    PathLength, Steps, NetDisplacement, DiscreteSteps, Success, Spl, AoriPositionMeasure,
    AoriPaperMeasure, StuckAnalysis, VlmAccounting, RetrievalStats, FirstTargetVisible,
)
LIGHT_MEASURES: tuple[type[Measure], ...] = tuple(
    m for m in DEFAULT_MEASURES if not m.needs)


def ordered(measures: Iterable[type[Measure]]) -> list[type[Measure]]:
    """Dependencies first (a small topological sort); a missing dependency is an error."""
    by_name = {m.name: m for m in measures}
    done: list[type[Measure]] = []
    seen: set[str] = set()

    def visit(m: type[Measure], stack: tuple[str, ...]) -> None:
        if m.name in seen:
            return
        if m.name in stack:
            raise ValueError(f"measure dependency cycle: {' -> '.join((*stack, m.name))}")
        for dep in m.depends_on:
            if dep not in by_name:
                raise ValueError(f"measure {m.name} needs {dep}, which is not configured")
            visit(by_name[dep], (*stack, m.name))
        seen.add(m.name)
        done.append(m)

    for m in measures:
        visit(m, ())
    return done


def evaluate_episode(steps: Iterable[EvalStep | StepRecord], episode: EpisodeRecord | None,
                     config: Config | None = None,
                     measures: Iterable[type[Measure]] = LIGHT_MEASURES,
                     context: Record | None = None) -> dict[str, Any]:
    """Run the measures over one episode's steps, streaming; return their results."""
    cfg = config or Config()
    instances = [m(cfg) for m in ordered(measures)]
    for m in instances:
        m.reset(episode, context or {})
    results: dict[str, Any] = {}
    for step in steps:
        es = step if isinstance(step, EvalStep) else EvalStep(step)
        for m in instances:
            m.update(es, results)
    for m in instances:
        # a measure's by-products follow its result, so the measures after it can read them
        results[m.name] = m.result(results)
        results.update(m.extras())
    return results
