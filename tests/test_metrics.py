"""Metric functions against numbers nobody here chose (the paper's, habitat-lab's)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from doraemon_replay.numeric.metrics import (
    AoriPaper,
    AoriPosition,
    aori,
    discrete_steps,
    path_eta,
    path_rho,
    spl,
    stuck_flags_consecutive,
    stuck_flags_rolling,
    stuck_window,
)


def test_spl_as_habitat_defines_it():
    assert spl(False, 5.0, 5.0) == 0.0
    assert spl(True, 5.0, 5.0) == 1.0
    assert spl(True, 5.0, 10.0) == 0.5
    assert spl(True, 5.0, 4.0) == 1.0  # a path shorter than l (grid over-estimate) caps at 1
    assert spl(True, None, 3.0) is None


@given(st.booleans(), st.floats(0.01, 50), st.floats(0, 100))
def test_spl_bounded_by_success(success, shortest, path):
    value = spl(success, shortest, path)
    assert 0.0 <= value <= float(success)


def test_step_conversion_reproduces_the_papers_table_at_25_degrees():
    table = [((1.27, 53), 9), ((1.7, 60), 10), ((1.1, 93), 9)]
    for (r, deg), expected in table:
        assert discrete_steps("move", r, math.radians(deg), delta_theta_deg=25) == expected
    assert discrete_steps("stop", 0, 0) == 1
    assert discrete_steps("move", 0.0, 0.0) == 1
    assert discrete_steps("move", 0.5, 0.0) == 2  # exact multiples do not round up
    assert discrete_steps("move", 1.7, math.radians(60)) == 7 + 2  # default 30 degrees


def test_aori_boundaries_and_case_one():
    assert aori(0.0, 0.0) == 0.0
    assert aori(1.0, 1.0) == 1.0
    acc = AoriPaper()
    cells = np.array([[i, j] for i in range(12) for j in range(12)])
    values = [acc.update(cells) for _ in range(100)]  # staying still for 100 steps
    assert values[-1] == 1.0 and acc.r_overlap == 1.0 and acc.d_norm == 1.0
    # The paper's case 2 arithmetic follows from the formula (0.317, not the printed 0.285).
    assert aori(0.076, 1.0) == pytest.approx(1 - 0.8 * 0.924**2)


def test_aori_position_uses_the_codes_integer_radius():
    acc = AoriPosition()
    assert acc.cells_radius == 2  # int(0.6 / 0.2) == 2 in floating point
    first = acc.update(0.05, 0.05)
    assert acc.r_overlap == 0.0 and 0.0 <= first <= 1.0
    for _ in range(50):
        last = acc.update(0.05, 0.05)
    # 13 cells, 51 steps: d = min(1, 51 / 13 / 10)
    assert acc.r_overlap == 1.0 and last == pytest.approx(1 - 0.2 * (1 - 51 / 130))
    for _ in range(79):
        last = acc.update(0.05, 0.05)
    assert last == 1.0


@given(st.lists(st.tuples(st.floats(-5, 5), st.floats(-5, 5)), min_size=1, max_size=30))
def test_aori_position_in_unit_interval(points):
    acc = AoriPosition()
    for x, y in points:
        assert 0.0 <= acc.update(x, y) <= 1.0


def test_eta_and_rho_on_known_trajectories():
    line = np.array([[0, 0], [1, 0], [2, 0], [3, 0]], float)
    assert path_eta(line) == 1.0 and path_rho(line, np.zeros(4)) == 0.0
    back_forth = np.array([[0, 0], [1, 0], [0, 0], [1, 0]], float)
    assert path_eta(back_forth) == pytest.approx(1 / 3)
    still = np.zeros((10, 2))
    assert path_eta(still) == 0.0 and path_rho(still, np.zeros(10)) == 0.0
    spin = np.linspace(0, 9 * 0.5, 10)
    assert path_rho(still, spin) == math.inf
    square = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float)
    assert path_rho(square, np.array([0, 0, math.pi / 2, math.pi])) == pytest.approx(math.pi / 3)


def test_stuck_scores_for_still_spinning_and_walking():
    still = stuck_window(np.zeros((10, 2)), np.zeros(10), np.zeros((0, 2)))
    assert still.score == 4 + 3  # eta 0 and no area gained; rho 0
    spinning = stuck_window(np.zeros((10, 2)), np.arange(10) * 0.6, np.zeros((0, 2)))
    assert spinning.score == 4 + 3 + 3 and spinning.rho == math.inf
    walk = np.stack([np.arange(10) * 0.8, np.zeros(10)], axis=1)
    walking = stuck_window(walk, np.zeros(10), np.zeros((0, 2)))
    assert walking.score == 0 and walking.area_gain > 0.35


def test_stuck_rules():
    scores = [None, None, 7, 7, 2, 7, 7, 7, 7]
    assert stuck_flags_consecutive(scores, 6.0, 3) == [False] * 7 + [True, True]
    rolling = stuck_flags_rolling([7, 7, 7, 7, 7, 0, 10], 6.0, 5)
    assert rolling == [False, False, False, False, True, False, True]
