"""Episodes of a house: (house seed, episode index) -> start pose, target, geodesic start distance.

The episode's generator is seeded with ``SeedSequence([house_seed, index])``,
so the same inputs give the same episode bit for bit, on every run.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from doraemon_replay.errors import HouseError
from doraemon_replay.types import OBJECTNAV_CATEGORIES, Pose, Task
from doraemon_replay.world.navworld import NavWorld

MIN_START_DISTANCE = 1.5
MAX_START_DISTANCE = 14.0


@dataclass(frozen=True)
class Episode:
    """One navigation episode of a house."""

    house_seed: int | None
    index: int
    seed: int  # the seed of the episode's own generator (agent RNG, escapes)
    start: Pose
    task: Task
    goal_ids: tuple[int, ...]
    geodesic_distance: float

    def to_dict(self) -> dict[str, object]:
        return {"house_seed": self.house_seed, "index": self.index, "seed": self.seed,
                "start": self.start.to_dict(), "task": self.task.to_dict(),
                "goal_ids": list(self.goal_ids), "geodesic_distance": self.geodesic_distance}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Episode:
        task = data["task"]
        assert isinstance(task, dict)
        return cls(house_seed=data["house_seed"], index=int(data["index"]),
                   seed=int(data["seed"]), start=Pose.from_dict(data["start"]),
                   task=Task(task["category"], task.get("instruction")),
                   goal_ids=tuple(int(i) for i in data["goal_ids"]),
                   geodesic_distance=float(data["geodesic_distance"]))


def episode_seed(house_seed: int | None, index: int) -> int:
    """The 63-bit seed of an episode's own generator."""
    ss = np.random.SeedSequence([int(house_seed or 0), int(index), 0xD0AE])
    return int(ss.generate_state(1, dtype=np.uint64)[0] >> np.uint64(1))


def make_episode(world: NavWorld, index: int, *, category: str | None = None) -> Episode:
    """The episode ``index`` of a house; ``category`` forces the target."""
    if isinstance(index, bool) or not isinstance(index, int | np.integer) or index < 0:
        raise HouseError(f"episode index must be a non-negative integer, got {index!r}")
    spec = world.spec
    rng = np.random.default_rng(np.random.SeedSequence([int(spec.seed or 0), int(index)]))
    present = [c for c in OBJECTNAV_CATEGORIES if c in spec.categories()]
    if category is not None:
        if category not in present:
            raise HouseError(f"target category {category!r} is not in this house "
                             f"(targets here: {', '.join(present) or 'none'})")
        choices = [category]
    else:
        choices = [c for c in present if _has_goal(world, c)]
        if not choices:
            raise HouseError("this house has no reachable ObjectNav target")
    target = choices[int(rng.integers(len(choices)))]
    goals = world.goal_ids(target)
    start = sample_start(world, rng, lambda x, y: world.distance_to_goal(x, y, target)[0])
    if start is None:
        raise HouseError(f"no start pose {MIN_START_DISTANCE}-{MAX_START_DISTANCE} m from a "
                         f"{target} in house {spec.seed}; try another episode index")
    pose, dist = start
    return Episode(house_seed=spec.seed, index=int(index),
                   seed=episode_seed(spec.seed, int(index)), start=pose,
                   task=Task(target), goal_ids=tuple(goals), geodesic_distance=dist)


def sample_start(world: NavWorld, rng: np.random.Generator,
                 distance: Callable[[float, float], float]) -> tuple[Pose, float] | None:
    """A start pose on the house's main floor whose ``distance`` to the goal (geodesic) is
    :data:`MIN_START_DISTANCE` to :data:`MAX_START_DISTANCE`, and that distance: every task
    kind's episodes start this way. None when 200 draws of ``rng`` found none."""
    grid = world.grid
    free_j, free_i = np.nonzero(grid.free & (grid.labels == grid.main_label))
    if len(free_j) == 0:
        raise HouseError("this house has no navigable floor")
    for _ in range(200):
        k = int(rng.integers(len(free_j)))
        x = round(float(grid.xs[free_i[k]] + rng.uniform(-0.4, 0.4) * grid.res), 4)
        y = round(float(grid.ys[free_j[k]] + rng.uniform(-0.4, 0.4) * grid.res), 4)
        if not grid.is_free(x, y):
            continue
        dist = distance(x, y)
        if not (MIN_START_DISTANCE <= dist <= MAX_START_DISTANCE):
            continue
        yaw = float(rng.uniform(-math.pi, math.pi))
        return Pose(x, y, 0.0, round(yaw, 5)), dist
    return None


def _has_goal(world: NavWorld, category: str) -> bool:
    try:
        world.goal_ids(category)
    except HouseError:
        return False
    return True
