"""The series stage: the per-step plots, from the evaluators' own measures and the step records.

Both AORIs, the stuck score, eta and rho come from ``evaluators.measures``
run with the log's own config, step by step, so ``doraemon view`` and
``doraemon eval`` show the same numbers for any preset; the stuck score is
the agent's own detector's, so it is also what the agent logged. The rest are the
logged decisions. One plot per scale (:data:`PLOTS`); every series is sent in
one ``send_columns`` call at the end.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from doraemon_replay.config import Config
from doraemon_replay.log.records import EpisodeRecord
from doraemon_replay.viz.bundles import StepBundle
from evaluators.measures import (
    AoriPaperMeasure,
    AoriPositionMeasure,
    EvalStep,
    Measure,
    StuckAnalysis,
    ordered,
)


@dataclass(frozen=True)
class Series:
    path: str  # under metrics/
    name: str
    color: tuple[int, int, int]
    step_shape: bool = False  # hold each value until the next step


@dataclass(frozen=True)
class Plot:
    group: str  # metrics/<group>/*
    title: str
    y_range: tuple[float, float] | None


PLOTS = (
    Plot("aori", "AORI (0..1, lower is better)", (0.0, 1.0)),
    Plot("stuck", "stuck score (points) vs threshold", None),
    Plot("motion", "eta (0..1) and rho (rad/m)", None),
    Plot("retrieval", "retrieval top score (0..1)", (0.0, 1.0)),
    Plot("decision", "stop vote, precision mode (0/1)", (-0.05, 1.05)),
)
SERIES = (
    Series("aori/paper", "AORI paper (visible region)", (230, 120, 20)),
    Series("aori/position", "AORI position (0.6 m disk)", (40, 120, 230)),
    # One stuck series: eval runs the agent's own detector (metrics.StuckDetector) over the
    # logged poses, so the agent's logged score is this series wherever the agent ran it.
    Series("stuck/score", "stuck score, the agent's detector (points)", (200, 30, 30)),
    Series("stuck/threshold", "threshold S_th (points)", (110, 110, 110)),
    Series("motion/eta", "eta, path efficiency (0..1)", (30, 160, 60)),
    Series("motion/rho", "rho, rotation per metre (rad/m)", (150, 60, 200)),
    Series("retrieval/top_score", "retrieval top score", (0, 160, 170)),
    Series("retrieval/failure_threshold", "failure threshold", (110, 110, 110)),
    Series("decision/stop_vote", "stop vote (0/1)", (200, 30, 30), step_shape=True),
    Series("decision/precision_mode", "precision mode (0/1)", (40, 120, 230), step_shape=True),
)
CHUNK = 64  # steps per send_columns batch
MEASURES: tuple[type[Measure], ...] = (AoriPositionMeasure, AoriPaperMeasure, StuckAnalysis)


def _num(v: Any) -> float:
    return float("nan") if v is None or (isinstance(v, float) and math.isinf(v)) else float(v)


class SeriesStage:
    def __init__(self, rr: Any, rec: Any, prefix: str, config: Config,
                 episode: EpisodeRecord | None, context: dict[str, Any]) -> None:
        self.rr, self.rec, self.p, self.config = rr, rec, prefix, config
        self.measures = [m(config) for m in ordered(MEASURES)]
        for m in self.measures:
            m.reset(episode, context)
        self.results: dict[str, Any] = {}
        self.steps: list[int] = []
        self.times: list[int] = []
        self.values: dict[str, list[float]] = {s.path: [] for s in SERIES}
        self.sent = 0  # steps already sent
        label = prefix.rstrip("/")
        for s in SERIES:
            rec.log(f"{prefix}metrics/{s.path}", rr.SeriesLines(
                colors=[s.color], names=[f"{label}: {s.name}" if label else s.name],
                widths=[2.0], interpolation_mode="StepAfter" if s.step_shape else None),
                static=True)

    @property
    def position_aori(self) -> Any:
        """The position-AORI accumulator (its visit counts draw the map's grid)."""
        return next(m for m in self.measures if isinstance(m, AoriPositionMeasure)).acc

    def step(self, b: StepBundle) -> None:
        obs = b.observation
        es = EvalStep(b.record, b.vlm, b.memory,
                      (lambda: obs.depth) if obs is not None else None,
                      (lambda: obs.segmentation) if obs is not None else None,
                      b.intrinsics())
        measured: dict[str, float | None] = {}
        for m in self.measures:
            m.update(es, self.results)
            measured.update(m.step_values())
        s = b.record
        decision, retrieval = s.decision, s.retrieval
        row = {
            "aori/paper": measured.get("aori_paper"),
            "aori/position": measured.get("aori_position"),
            "stuck/score": measured.get("stuck_score"),
            "stuck/threshold": self.config.stuck.score_threshold,
            "motion/eta": measured.get("eta"),
            "motion/rho": measured.get("rho"),
            "retrieval/top_score": retrieval.best if retrieval else None,
            "retrieval/failure_threshold": self.config.retrieval.failure_threshold,
            "decision/stop_vote": decision.stop_vote if decision else None,
            "decision/precision_mode": (None if s.precision_mode is None
                                        else float(bool(s.precision_mode))),
        }
        for path, v in row.items():
            self.values[path].append(_num(v))
        self.steps.append(b.step)
        self.times.append(b.t_ns)
        if len(self.steps) - self.sent >= CHUNK:
            self._send()

    def index(self, start: int = 0) -> list[Any]:
        rr = self.rr
        return [rr.TimeColumn("step", sequence=self.steps[start:]),
                rr.TimeColumn("sim_time", duration=[t / 1e9 for t in self.times[start:]])]

    def _send(self) -> None:
        """The steps not sent yet, one column batch per series (a viewer streaming the
        recording draws the plots as it goes, not only at the end)."""
        start = self.sent
        if start >= len(self.steps):
            return
        idx = self.index(start)
        for path, values in self.values.items():
            self.rec.send_columns(f"{self.p}metrics/{path}", indexes=idx,
                                  columns=self.rr.Scalars.columns(scalars=values[start:]))
        self.sent = len(self.steps)

    def finish(self) -> None:
        self._send()

    def send_marks(self, steps: Sequence[int], entity: str) -> None:
        """A 0/1 series over this episode's steps (1 where ``steps`` holds the step)."""
        if self.steps:
            marked = set(steps)
            self.rec.send_columns(entity, indexes=self.index(), columns=self.rr.Scalars.columns(
                scalars=[1.0 if k in marked else 0.0 for k in self.steps]))
