"""The per-step series the viewer and the evaluators share are incremental and exact.

Each accumulator is checked against the direct definition (every earlier step,
the whole history) on seeded random walks, with points on cell boundaries.
"""

from __future__ import annotations

import math

import numpy as np

from doraemon_replay.config import Config
from doraemon_replay.numeric.metrics import (
    AoriPaper,
    AoriPosition,
    CoveredCells,
    aori,
    covered_keys,
    score_window,
)
from evaluators.measures import StuckAnalysis, as_steps, evaluate_episode


def _walk(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    xy = np.cumsum(rng.normal(0.0, 0.3, size=(n, 2)), axis=0)
    xy[::7] = np.round(xy[::7] * 4) / 4  # exactly on 0.25 m cell boundaries
    return xy


def _paper_direct(steps: list[np.ndarray], threshold: int, grid: float, eta: float,
                  map_area: float) -> list[float]:
    out, seen, counts = [], [], {}
    for t, cells in enumerate(steps, start=1):
        keys = np.unique((cells[:, 0] << 32) ^ (cells[:, 1] & 0xFFFFFFFF))
        r = 0.0
        if seen:
            hits = sum(1 for prev in seen
                       if np.count_nonzero(np.isin(prev, keys, assume_unique=True)) >= threshold)
            r = hits / (t - 1)
        seen.append(keys)
        for k in keys.tolist():
            counts[k] = counts.get(k, 0) + 1
        lam = eta * len(counts) * grid * grid / map_area * t
        n_obs = sum(1 for c in counts.values() if c >= threshold)
        out.append(aori(r, min(1.0, n_obs / lam) if lam > 0 else 0.0))
    return out


def test_paper_aori_matches_the_loop_over_earlier_steps():
    rng = np.random.default_rng(3)
    centres = (_walk(120, 1) / 0.1).astype(np.int64)
    steps = [c + rng.integers(-6, 7, size=(40, 2)) for c in centres]
    for threshold in (1, 3, 5):
        acc = AoriPaper(explore_threshold=threshold)
        got = [acc.update(c) for c in steps]
        assert got == _paper_direct(steps, threshold, 0.1, 0.8, 2500.0)


def test_position_aori_matches_the_count_over_all_cells():
    xy = _walk(200, 2)
    acc = AoriPosition()
    for x, y in xy:
        got = acc.update(float(x), float(y))
        cells = len(acc._counts)
        revisited = sum(1 for c in acc._counts.values() if c > 1)
        assert got == aori(revisited / cells, min(1.0, acc.steps / cells / 10.0))


def test_covered_cells_grow_exactly_as_covered_keys():
    xy = _walk(150, 4)
    cells = CoveredCells(0.25)
    for i, (x, y) in enumerate(xy):
        cells.add(float(x), float(y))
        assert cells.keys == set(covered_keys(xy[:i + 1], 0.25).tolist())


def test_stuck_analysis_matches_scoring_each_window_over_the_whole_history():
    xy = _walk(160, 5)
    xy[60:90] = xy[60] + np.random.default_rng(6).normal(0, 0.02, size=(30, 2))  # stuck spell
    yaw = np.cumsum(np.random.default_rng(7).normal(0, 0.5, size=len(xy)))
    records = [{"step": i, "t_ns": i, "pose": {"x": float(x), "y": float(y), "z": 0.0,
                                               "yaw": float(a)}}
               for i, ((x, y), a) in enumerate(zip(xy, yaw, strict=True))]
    cfg = Config()
    res = evaluate_episode(as_steps(records), None, cfg, (StuckAnalysis,))["stuck"]
    w = cfg.stuck.window
    for i in range(len(xy)):
        if i + 1 < w:
            assert res["scores"][i] is None
            continue
        direct = score_window(cfg.stuck, xy[i + 1 - w:i + 1], yaw[i + 1 - w:i + 1], xy[:i + 1 - w])
        assert res["scores"][i] == direct.score
        assert res["eta"][i] == direct.eta
        assert res["rho"][i] == (None if math.isinf(direct.rho) else direct.rho)
    assert any(res["flags"])


def test_agent_stuck_detector_matches_scoring_over_the_whole_history() -> None:
    """The agent's detector keeps the earlier path's cells as points leave the window; its
    states equal scoring each window against the whole earlier path, restarts included."""
    from doraemon_replay.agent.ensurance import StuckDetector
    from doraemon_replay.config import apply_overrides
    from doraemon_replay.types import Pose

    for unit in ("steps", "memory_nodes"):
        cfg = apply_overrides(Config(), [f"stuck.unit={unit}"]).stuck
        for seed in range(4):
            xy = _walk(70, seed)
            yaw = np.random.default_rng(seed + 10).uniform(-math.pi, math.pi, len(xy))
            added = np.random.default_rng(seed + 20).random(len(xy)) < 0.6
            det = StuckDetector(cfg)
            compared = 0
            path: list[tuple[float, float]] = []
            yaws: list[float] = []
            for k in range(len(xy)):
                state = det.update(Pose(float(xy[k, 0]), float(xy[k, 1]), yaw=float(yaw[k])),
                                   node_added=bool(added[k]))
                if unit == "steps" or added[k]:
                    path.append((float(xy[k, 0]), float(xy[k, 1])))
                    yaws.append(float(yaw[k]))
                if len(path) >= cfg.window and (unit == "steps" or added[k]):
                    arr = np.array(path)
                    want = score_window(cfg, arr[-cfg.window:], np.array(yaws[-cfg.window:]),
                                        arr[:-cfg.window])
                    assert (state.score, state.eta, state.area_gain) == (
                        want.score, want.eta, want.area_gain), (unit, seed, k)
                    compared += 1
                if k % 23 == 22:  # an escape: the detector starts over from the last point
                    det.restart()
                    path, yaws = path[-1:], yaws[-1:]
            assert compared >= 10  # windows with an earlier path were scored and compared
