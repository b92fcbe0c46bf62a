"""Nav-Ensurance: stuck detection, context-aware escapes, precision mode.

The stuck detector is the shared one (``doraemon_replay.numeric.metrics.StuckDetector``),
the same one the evaluators run on logs. The ``paper`` preset scores a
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
from doraemon_replay.config import EscapeConfig
from doraemon_replay.numeric.metrics import StuckDetector, StuckState
from doraemon_replay.types import Action, Pose, wrap_angle

__all__ = ["Escape", "StuckDetector", "StuckState", "choose_escape"]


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
