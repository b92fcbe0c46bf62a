"""Geodesic distances: never shorter than the straight line, and detours around walls."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from doraemon_replay.world.generator import generate_house
from doraemon_replay.world.geometry import Obstacles2D
from doraemon_replay.world.navgrid import NavGrid
from doraemon_replay.world.parts import Part, house_parts

SPEC = generate_house(4)
OBST = Obstacles2D.from_parts(house_parts(SPEC))
GRID = NavGrid(OBST, SPEC.bounds, radius=0.17, margin=0.01, resolution=0.05)
FREE_J, FREE_I = np.nonzero(GRID.free & (GRID.labels == GRID.main_label))


def _point(k: int) -> tuple[float, float]:
    k %= len(FREE_J)
    return float(GRID.xs[FREE_I[k]]), float(GRID.ys[FREE_J[k]])


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 10**9), st.integers(0, 10**9), st.floats(-0.02, 0.02),
       st.floats(-0.02, 0.02))
def test_geodesic_at_least_euclidean(a, b, dx, dy):
    ax, ay = _point(a)
    bx, by = _point(b)
    goal = np.zeros(GRID.shape, bool)
    goal[GRID.cell_of(bx, by)] = True
    field = GRID.distance_field(goal)
    x, y = ax + dx, ay + dy
    d = GRID.geodesic(x, y, field)
    assert d >= math.hypot(x - bx, y - by) - 1e-9


def _room(with_wall: bool) -> NavGrid:
    parts = [Part("box", 2.0, -0.05, 1.0, (2.1, 0.05, 1.0), 0.0, (1, 1, 1, 1), 0, "wall"),
             Part("box", 2.0, 4.05, 1.0, (2.1, 0.05, 1.0), 0.0, (1, 1, 1, 1), 0, "wall"),
             Part("box", -0.05, 2.0, 1.0, (0.05, 2.1, 1.0), 0.0, (1, 1, 1, 1), 0, "wall"),
             Part("box", 4.05, 2.0, 1.0, (0.05, 2.1, 1.0), 0.0, (1, 1, 1, 1), 0, "wall")]
    if with_wall:  # a wall across the middle with a gap at the top
        parts.append(Part("box", 2.0, 1.5, 1.0, (0.05, 1.5, 1.0), 0.0, (1, 1, 1, 1), 0, "wall"))
    return NavGrid(Obstacles2D.from_parts(parts), (-0.2, -0.2, 4.2, 4.2), radius=0.17,
                   margin=0.01, resolution=0.05)


def test_open_room_geodesic_close_to_straight_line():
    grid = _room(False)
    goal = np.zeros(grid.shape, bool)
    goal[grid.cell_of(3.5, 0.5)] = True
    d = grid.geodesic(0.5, 0.5, grid.distance_field(goal))
    assert 3.0 <= d <= 3.0 * 1.09  # 8-connected grid paths overshoot by at most ~8%


def test_wall_forces_a_detour():
    grid = _room(True)
    goal = np.zeros(grid.shape, bool)
    goal[grid.cell_of(3.0, 0.5)] = True
    d = grid.geodesic(1.0, 0.5, grid.distance_field(goal))
    # around the wall's end at y = 3.0 plus clearance: at least 2 * hypot(1, 2.68)
    assert d >= 2 * math.hypot(0.85, 2.6)
    unreachable = np.zeros(grid.shape, bool)
    assert math.isinf(grid.geodesic(1.0, 0.5, grid.distance_field(unreachable)))
