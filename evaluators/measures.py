"""Measures in habitat-lab's style: ``reset`` / ``update(step record)`` / ``result``.

A step record is a dict with at least ``pose`` and ``pose_after`` (``x``,
``y``, ``yaw``), ``moved`` (metres) and ``action`` (``type``, ``r``,
``theta``); the episode record holds ``success`` and ``geodesic_distance``.
Each measure names the measures it depends on; :func:`evaluate_episode`
runs them in that order.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Iterable, Mapping
from typing import Any, ClassVar

import numpy as np
from doraemon_replay.config import Config
from doraemon_replay.metrics import AoriPosition, discrete_steps, spl, stuck_window

Record = Mapping[str, Any]


class Measure(ABC):
    """One metric over an episode's steps."""

    name: ClassVar[str]
    depends_on: ClassVar[tuple[str, ...]] = ()

    def __init__(self, config: Config) -> None:
        self.config = config

    def reset(self, episode: Record | None) -> None:
        self.episode = episode

    def update(self, step: Record, results: Mapping[str, Any]) -> None:  # noqa: B027
        """Fold in one step; ``results`` holds the current values of the dependencies.

        Measures that only read the episode record keep this no-op.
        """

    @abstractmethod
    def result(self, results: Mapping[str, Any]) -> Any:
        """The measure's value for the episode."""


class PathLength(Measure):
    name = "path_length"

    def reset(self, episode: Record | None) -> None:
        super().reset(episode)
        self.total = 0.0

    def update(self, step: Record, results: Mapping[str, Any]) -> None:
        self.total += float(step["moved"] or 0.0)

    def result(self, results: Mapping[str, Any]) -> float:
        return self.total


class Steps(Measure):
    name = "steps"

    def reset(self, episode: Record | None) -> None:
        super().reset(episode)
        self.count = 0

    def update(self, step: Record, results: Mapping[str, Any]) -> None:
        self.count += 1

    def result(self, results: Mapping[str, Any]) -> int:
        return self.count


class DiscreteSteps(Measure):
    name = "discrete_steps"

    def reset(self, episode: Record | None) -> None:
        super().reset(episode)
        self.count = 0

    def update(self, step: Record, results: Mapping[str, Any]) -> None:
        action = step.get("action")
        if action is None:
            return
        self.count += discrete_steps(str(action["type"]), float(action["r"]),
                                     float(action["theta"]),
                                     forward_step=self.config.steps.forward_step,
                                     delta_theta_deg=self.config.steps.delta_theta_deg)

    def result(self, results: Mapping[str, Any]) -> int:
        return self.count


class Success(Measure):
    name = "success"

    def result(self, results: Mapping[str, Any]) -> bool | None:
        if self.episode is None or self.episode.get("success") is None:
            return None
        return bool(self.episode["success"])


class Spl(Measure):
    name = "spl"
    depends_on = ("success", "path_length")

    def result(self, results: Mapping[str, Any]) -> float | None:
        if results["success"] is None or self.episode is None:
            return None
        geo = self.episode.get("geodesic_distance")
        return spl(bool(results["success"]), None if geo is None else float(geo),
                   float(results["path_length"]))


class AoriPositionMeasure(Measure):
    """The authors' code's AORI on positions; the value after the last step."""

    name = "aori_position"

    def reset(self, episode: Record | None) -> None:
        super().reset(episode)
        a = self.config.aori
        self.acc = AoriPosition(grid=a.position_grid, radius=a.position_radius, w_c=a.w_c, w_d=a.w_d)
        self.value: float | None = None

    def update(self, step: Record, results: Mapping[str, Any]) -> None:
        pose = step["pose_after"] or step["pose"]
        self.value = self.acc.update(float(pose["x"]), float(pose["y"]))

    def result(self, results: Mapping[str, Any]) -> float | None:
        return self.value


class StuckScores(Measure):
    """Per-step stuck score over the last ``stuck.window`` poses (None until it fills)."""

    name = "stuck_scores"

    def reset(self, episode: Record | None) -> None:
        super().reset(episode)
        self.xy: list[tuple[float, float]] = []
        self.yaw: list[float] = []
        self.scores: list[float | None] = []

    def update(self, step: Record, results: Mapping[str, Any]) -> None:
        if not self.xy:
            p = step["pose"]
            self.xy.append((float(p["x"]), float(p["y"])))
            self.yaw.append(float(p["yaw"]))
        p = step["pose_after"] or step["pose"]
        self.xy.append((float(p["x"]), float(p["y"])))
        self.yaw.append(float(p["yaw"]))
        s = self.config.stuck
        if len(self.xy) < s.window:
            self.scores.append(None)
            return
        xy = np.array(self.xy)
        w = stuck_window(xy[-s.window:], np.array(self.yaw[-s.window:]), xy[:-s.window],
                         eta_threshold=s.eta_threshold, eta_points=s.eta_points,
                         area_gain_threshold=s.area_gain_threshold, area_points=s.area_points,
                         area_cell=s.area_cell, rho_threshold=s.rho_threshold,
                         rho_path_max=s.rho_path_max, rho_points=s.rho_points)
        self.scores.append(w.score)

    def result(self, results: Mapping[str, Any]) -> list[float | None]:
        return list(self.scores)


DEFAULT_MEASURES: tuple[type[Measure], ...] = (
    PathLength, Steps, DiscreteSteps, Success, Spl, AoriPositionMeasure, StuckScores,
)


def _ordered(measures: Iterable[type[Measure]]) -> list[type[Measure]]:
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


def evaluate_episode(steps: Iterable[Record], episode: Record | None, config: Config | None = None,
                     measures: Iterable[type[Measure]] = DEFAULT_MEASURES) -> dict[str, Any]:
    """Run the measures over one episode's step records, streaming; return their results."""
    cfg = config or Config()
    instances = [m(cfg) for m in _ordered(measures)]
    for m in instances:
        m.reset(episode)
    results: dict[str, Any] = {}
    for step in steps:
        for m in instances:
            m.update(step, results)
    for m in instances:
        results[m.name] = m.result(results)
    return results
