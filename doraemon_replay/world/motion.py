"""Moving a round body through footprints: rotate, then move forward until blocked, maybe slide.

The path is probed every ``probe_step`` metres with exact signed distances.
A probe is accepted only with at least ``radius + margin`` of clearance, and
``margin >= probe_step / 2`` keeps the body clear between probes too (the
distance field is 1-Lipschitz), so no accepted pose touches an obstacle.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from doraemon_replay.numeric import fixedmath
from doraemon_replay.world.geometry import Obstacles2D


@dataclass(frozen=True, slots=True)
class MoveResult:
    x: float
    y: float
    moved: float  # metres actually walked, sliding included
    collided: bool


def _normal(obstacles: Obstacles2D, p: np.ndarray, h: float = 1e-4) -> np.ndarray:
    offsets = np.array([[h, 0.0], [-h, 0.0], [0.0, h], [0.0, -h]])
    pts = p[None, :] + offsets
    d = obstacles.distance(pts)
    g = np.array([d[0] - d[1], d[2] - d[3]])
    n = float(np.hypot(*g))
    return g / n if n > 0 else np.zeros(2)


def move_forward(obstacles: Obstacles2D, x: float, y: float, yaw: float, distance: float, *,
                 radius: float, margin: float, probe_step: float, slide: bool) -> MoveResult:
    """Walk ``distance`` along ``yaw`` from (x, y); stop at the last free probe, optionally slide."""
    need = radius + margin
    pos = np.array([x, y], dtype=np.float64)
    if distance <= 0.0:
        return MoveResult(x, y, 0.0, False)
    if obstacles.distance(pos[None])[0] < need:
        return MoveResult(x, y, 0.0, True)
    direction = np.array([math.cos(yaw), math.sin(yaw)])
    remaining = float(distance)
    moved = 0.0
    collided = False
    for _ in range(2 if slide else 1):
        n = max(1, math.ceil(remaining / probe_step))
        steps = np.minimum(np.arange(1, n + 1) * probe_step, remaining)
        samples = pos + steps[:, None] * direction
        bad = obstacles.distance(samples) < need
        if not bad.any():
            moved += remaining
            pos = samples[-1]
            break
        first = int(np.argmax(bad))
        walked = float(steps[first - 1]) if first > 0 else 0.0
        if first > 0:
            pos = samples[first - 1]
        moved += walked
        remaining -= walked
        collided = True
        if not slide:
            break
        normal = _normal(obstacles, samples[first])
        tangent = direction - fixedmath.dot(direction, normal) * normal
        length = float(np.hypot(*tangent))
        if length < 1e-6 or remaining <= 1e-9:
            break
        remaining *= length  # only the tangential share of the blocked motion is walked
        direction = tangent / length
    return MoveResult(float(pos[0]), float(pos[1]), float(moved), collided)
