"""Nav-Ensurance: stuck detection, context-aware escapes, precision mode.

Stuck windows use the shared metric functions (``doraemon_replay.metrics``),
the same ones the evaluators run on logs. The ``paper`` preset scores a
window of the last ``window`` steps and flags stuck after ``consecutive``
windows at or above ``score_threshold``; ``authors_code`` scores windows of
memory-node poses and flags when the mean of the last ``rolling_windows``
scores exceeds the threshold. After an escape the detector starts over, so
one stuck spell gives one escape.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from doraemon_replay.agent.proposer import Candidate
from doraemon_replay.config import EscapeConfig, StuckConfig
from doraemon_replay.metrics import CoveredCells, score_window
from doraemon_replay.types import Action, Pose, wrap_angle


@dataclass(frozen=True)
class StuckState:
    eta: float | None
    rho: float | None  # None for "no window yet" and for an infinite rho
    rho_infinite: bool
    area_gain: float | None
    score: float | None
    flag: bool

    def to_dict(self) -> dict[str, object]:
        return {"eta": self.eta, "rho": self.rho, "rho_infinite": self.rho_infinite,
                "area_gain": self.area_gain, "score": self.score, "flag": self.flag}


class StuckDetector:
    def __init__(self, cfg: StuckConfig) -> None:
        self.cfg = cfg
        self.xy: list[tuple[float, float]] = []
        self.yaw: list[float] = []
        self.scores: list[float] = []
        self.run = 0
        self.last = StuckState(None, None, False, None, None, False)
        # The cells of the path before the window, kept as points leave it (O(1) a step,
        # the keys metrics.covered_keys gives the whole earlier path).
        self.history = CoveredCells(cfg.area_cell)
        self._history_len = 0

    def restart(self) -> None:
        """Forget the scores (after an escape) but keep the path history."""
        self.scores.clear()
        self.run = 0
        self.xy = self.xy[-1:]
        self.yaw = self.yaw[-1:]
        self.history = CoveredCells(self.cfg.area_cell)
        self._history_len = 0

    def update(self, pose: Pose, *, node_added: bool) -> StuckState:
        cfg = self.cfg
        if cfg.unit == "memory_nodes" and not node_added:
            return self.last  # the code's rule moves on memory nodes, not steps
        self.xy.append((pose.x, pose.y))
        self.yaw.append(pose.yaw)
        if len(self.xy) < cfg.window:
            self.last = StuckState(None, None, False, None, None, False)
            return self.last
        while self._history_len < len(self.xy) - cfg.window:
            self.history.add(*self.xy[self._history_len])
            self._history_len += 1
        w = score_window(cfg, np.array(self.xy[-cfg.window:]), np.array(self.yaw[-cfg.window:]),
                         None, history=self.history)
        self.scores.append(w.score)
        if cfg.rule == "consecutive":
            self.run = self.run + 1 if w.score >= cfg.score_threshold else 0
            flag = self.run >= cfg.consecutive
        else:
            recent = self.scores[-cfg.rolling_windows:]
            flag = len(recent) == cfg.rolling_windows and sum(recent) / len(recent) > cfg.score_threshold
        inf = math.isinf(w.rho)
        self.last = StuckState(w.eta, None if inf else w.rho, inf, w.area_gain, w.score, flag)
        return self.last


@dataclass(frozen=True)
class Escape:
    kind: str  # "corner" | "narrow" | "ambiguous"
    action: Action
    draw: float | None  # the random draw used, if any (from the agent's seeded RNG)

    def to_dict(self) -> dict[str, object]:
        return {"kind": self.kind, "action": self.action.to_dict(), "draw": self.draw}


def choose_escape(candidates: Sequence[Candidate], thetas: np.ndarray, r_free: np.ndarray,
                  pose: Pose, history: Sequence[tuple[float, float]], rng: np.random.Generator,
                  cfg: EscapeConfig) -> Escape:
    """Pick the escape from context: a corner or dead end, a narrow passage, or ambiguity."""
    arrows = [c for c in candidates if c.kind == "arrow"]
    left = float(np.sum(r_free[thetas > 0]))
    right = float(np.sum(r_free[thetas < 0]))
    if not arrows or float(np.max(r_free, initial=0.0)) < 1.0:
        turn = cfg.corner_turn if left >= right else -cfg.corner_turn
        return Escape("corner", Action("escape", 0.0, turn), None)
    spread = max(c.theta for c in arrows) - min(c.theta for c in arrows)
    if len(arrows) <= 2 and spread < math.radians(40):
        u = float(rng.uniform(-cfg.random_turn_max, cfg.random_turn_max))
        return Escape("narrow", Action("escape", cfg.backward_step, wrap_angle(math.pi + u)), u)
    heading = None
    for (x0, y0), (x1, y1) in zip(reversed(history[:-1]), reversed(history[1:]), strict=False):
        if math.hypot(x1 - x0, y1 - y0) > 0.1:
            heading = math.atan2(y1 - y0, x1 - x0)
            break
    base = pose.yaw if heading is None else heading
    sign = 1.0 if rng.random() < 0.5 else -1.0
    theta = wrap_angle(base + sign * math.pi / 2 - pose.yaw)
    return Escape("ambiguous", Action("escape", cfg.sidestep, theta), sign)
