"""A ground-truth shortest-path follower: the upper bound any agent is compared with.

It reads the geodesic field of the nearest goal, walks down it in polar moves
of at most ``max_step`` along lines of sight, turns to face the object once at
a viewpoint, and stops. It uses privileged simulator knowledge, so it is a
baseline and a test driver, never the agent.
"""

from __future__ import annotations

import math

import numpy as np

from doraemon_replay.types import Action, Pose, wrap_angle
from doraemon_replay.world.navworld import NavWorld


class ShortestPathFollower:
    def __init__(self, world: NavWorld, category: str, *, max_step: float = 1.5) -> None:
        self.world = world
        self.category = category
        self.max_step = max_step
        self._faced = False

    def _goal(self, pose: Pose) -> int | None:
        _, oid = self.world.distance_to_goal(pose.x, pose.y, self.category)
        return oid

    def act(self, pose: Pose) -> Action:
        oid = self._goal(pose)
        if oid is None:
            return Action.stop()
        grid = self.world.grid
        field = self.world.field(oid)
        dist = grid.geodesic(pose.x, pose.y, field)
        if dist <= self.world.config.success.distance * 0.5:
            obj = self.world.spec.object(oid)
            turn = wrap_angle(math.atan2(obj.y - pose.y, obj.x - pose.x) - pose.yaw)
            if abs(turn) > math.radians(10) and not self._faced:
                self._faced = True
                return Action.move(0.0, turn)
            return Action.stop()
        self._faced = False
        target = self._lookahead(pose, field)
        dx, dy = target[0] - pose.x, target[1] - pose.y
        return Action.move(min(self.max_step, math.hypot(dx, dy)),
                           wrap_angle(math.atan2(dy, dx) - pose.yaw))

    def _lookahead(self, pose: Pose, field: np.ndarray) -> tuple[float, float]:
        """The farthest cell down the field that is in straight, collision-free reach."""
        grid = self.world.grid
        cell = grid.cell_of(pose.x, pose.y)
        assert cell is not None
        path = [cell]
        walked = 0.0
        while walked < self.max_step:
            j, i = path[-1]
            best, best_v = None, field[j, i]
            for dj in (-1, 0, 1):
                for di in (-1, 0, 1):
                    nj, ni = j + dj, i + di
                    if (dj or di) and 0 <= nj < field.shape[0] and 0 <= ni < field.shape[1] \
                            and field[nj, ni] < best_v:
                        best, best_v = (nj, ni), field[nj, ni]
            if best is None:
                break
            walked += grid.res * math.hypot(best[0] - j, best[1] - i)
            path.append(best)
        need = grid.radius + grid.margin
        start = np.array([pose.x, pose.y])
        for cell in reversed(path[1:]):
            end = np.array(grid.center(cell))
            n = max(2, math.ceil(np.hypot(*(end - start)) / 0.02) + 1)
            pts = start + np.linspace(0, 1, n)[:, None] * (end - start)
            if np.all(grid.obstacles.distance(pts) >= need):
                return float(end[0]), float(end[1])
        return grid.center(path[min(1, len(path) - 1)])
