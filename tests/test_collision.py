"""No pose is ever inside an obstacle, checked by MuJoCo's own narrow phase."""

from __future__ import annotations

import math

import mujoco
import numpy as np

from doraemon_replay.config import SimConfig
from doraemon_replay.sim.build import compile_house
from doraemon_replay.world.generator import generate_house
from doraemon_replay.world.motion import move_forward
from doraemon_replay.world.navgrid import NavGrid


def _mujoco_clearance(house, data, x, y, candidates):
    """Smallest distance from the agent's cylinder to the candidate geoms, by mj_geomDistance."""
    ax, ay, ayaw = house.qpos_adr
    data.qpos[ax], data.qpos[ay], data.qpos[ayaw] = x, y, 0.0
    mujoco.mj_kinematics(house.model, data)
    fromto = np.zeros(6)
    best = math.inf
    for g in candidates:
        if np.hypot(*(data.geom_xpos[g][:2] - (x, y))) > house.model.geom_rbound[g] + 0.5:
            continue
        d = mujoco.mj_geomDistance(house.model, data, house.agent_geom, g, 1.0, fromto)
        best = min(best, d)
    return best


def test_thousands_of_random_moves_never_enter_an_obstacle():
    cfg = SimConfig()
    rng = np.random.default_rng(1234)
    checked = 0
    for seed in (0, 3, 7):
        house = compile_house(generate_house(seed), cfg)
        data = mujoco.MjData(house.model)
        names = [mujoco.mj_id2name(house.model, mujoco.mjtObj.mjOBJ_GEOM, g) or ""
                 for g in range(house.model.ngeom)]
        candidates = [g for g, n in enumerate(names)
                      if g != house.agent_geom and not n.startswith("floor")]
        grid = NavGrid(house.obstacles, house.spec.bounds, radius=cfg.agent_radius,
                       margin=cfg.clearance_margin, resolution=cfg.grid_resolution)
        fj, fi = np.nonzero(grid.free & (grid.labels == grid.main_label))
        k = int(rng.integers(len(fj)))
        x, y = float(grid.xs[fi[k]]), float(grid.ys[fj[k]])
        for step in range(700):
            yaw = float(rng.uniform(-math.pi, math.pi))
            r = float(rng.choice([rng.uniform(0, 0.3), rng.uniform(0, 1.7), rng.uniform(1.7, 4)]))
            res = move_forward(house.obstacles, x, y, yaw, r, radius=cfg.agent_radius,
                               margin=cfg.clearance_margin, probe_step=cfg.probe_step,
                               slide=bool(step % 2))
            assert res.moved <= r + 1e-9
            assert math.hypot(res.x - x, res.y - y) <= res.moved + 1e-9
            clearance = _mujoco_clearance(house, data, res.x, res.y, candidates)
            assert clearance >= -1e-9, (seed, step, res)
            # and along the way: the midpoint of the straight part is clear too
            mid = _mujoco_clearance(house, data, (res.x + x) / 2, (res.y + y) / 2, candidates)
            assert mid >= -1e-9 or res.collided
            x, y = res.x, res.y
            checked += 1
    assert checked >= 2000


def test_slide_walks_along_a_wall_and_reports_it():
    from doraemon_replay.world.geometry import Obstacles2D
    from doraemon_replay.world.parts import Part

    wall = Obstacles2D.from_parts([Part("box", 1.0, 0.0, 1.0, (0.05, 3.0, 1.0), 0.0,
                                        (1, 1, 1, 1), 0, "wall")])
    yaw = math.radians(30)  # hit the wall at x = 0.95 obliquely
    stop = move_forward(wall, 0.0, 0.0, yaw, 2.0, radius=0.17, margin=0.01, probe_step=0.02,
                        slide=False)
    slide = move_forward(wall, 0.0, 0.0, yaw, 2.0, radius=0.17, margin=0.01, probe_step=0.02,
                         slide=True)
    assert stop.collided and slide.collided
    assert stop.x <= 0.95 - 0.18 + 1e-9 and slide.x <= 0.95 - 0.18 + 1e-9
    assert slide.y > stop.y + 0.3  # it kept going along the wall
    assert slide.moved > stop.moved
    assert wall.distance(np.array([[slide.x, slide.y]]))[0] >= 0.18 - 1e-9
