"""GOAT lifelong episodes: a seeded sequence of subgoals of mixed kinds in one house.

Episode ``index`` of a house is seeded with ``SeedSequence([house_seed, index,
0x60A7])`` (its own stream: ObjectNav episodes of the same index do not move).
The first subgoal starts from a sampled pose; every later one starts where the
agent stopped (or ran out of its subgoal's steps), so its geodesic distance is
measured by the runner, from that pose.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from doraemon_replay.errors import HouseError
from doraemon_replay.types import Pose
from doraemon_replay.world.episodes import (
    MAX_START_DISTANCE,
    MIN_START_DISTANCE,
    Episode,
    sample_start,
)
from doraemon_replay.world.goals import GOAL_KINDS, Goal, house_goals
from doraemon_replay.world.navworld import NavWorld

MIN_SUBGOALS, MAX_SUBGOALS = 1, 10
GOAT_SALT = 0x60A7


@dataclass(frozen=True)
class GoatEpisode:
    """One lifelong episode: the start pose and the subgoal sequence."""

    house_seed: int | None
    index: int
    seed: int  # the seed of the agent's own generator (escapes), as for ObjectNav
    start: Pose
    subgoals: tuple[Goal, ...]
    geodesic_distance: float  # from the start pose to the first subgoal

    def subgoal_episode(self, k: int, start: Pose, geodesic: float) -> Episode:
        """Subgoal ``k`` as the environment's episode (its task and goal objects)."""
        goal = self.subgoals[k]
        return Episode(house_seed=self.house_seed, index=self.index, seed=self.seed,
                       start=start, task=goal.task(), goal_ids=goal.object_ids,
                       geodesic_distance=geodesic)

    def to_dict(self) -> dict[str, Any]:
        """The metadata's ``episode`` (an ObjectNav reader sees the first subgoal's fields)."""
        first = self.subgoal_episode(0, self.start, self.geodesic_distance).to_dict()
        return {**first, "task_kind": "goat", "subgoals": [g.to_dict() for g in self.subgoals]}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> GoatEpisode:
        return cls(house_seed=data["house_seed"], index=int(data["index"]), seed=int(data["seed"]),
                   start=Pose.from_dict(data["start"]),
                   subgoals=tuple(Goal.from_dict(g) for g in data["subgoals"]),
                   geodesic_distance=float(data["geodesic_distance"]))


def goat_seed(house_seed: int | None, index: int) -> int:
    ss = np.random.SeedSequence([int(house_seed or 0), int(index), GOAT_SALT, 1])
    return int(ss.generate_state(1, dtype=np.uint64)[0] >> np.uint64(1))


def make_goat_episode(world: NavWorld, index: int, subgoals: int = 6) -> GoatEpisode:
    """GOAT episode ``index`` of a house with ``subgoals`` subgoals of mixed kinds: the first
    three cover every kind the house offers (in a seeded order), the rest are drawn at
    random; the same goal never comes twice in a row."""
    if isinstance(index, bool) or not isinstance(index, int | np.integer) or index < 0:
        raise HouseError(f"episode index must be a non-negative integer, got {index!r}")
    if not MIN_SUBGOALS <= subgoals <= MAX_SUBGOALS:
        raise HouseError(f"a GOAT episode has {MIN_SUBGOALS} to {MAX_SUBGOALS} subgoals, "
                         f"got {subgoals}")
    spec = world.spec
    rng = np.random.default_rng(np.random.SeedSequence([int(spec.seed or 0), int(index),
                                                        GOAT_SALT]))
    by_kind = {k: [g for g in house_goals(world) if g.kind == k] for k in GOAL_KINDS}
    kinds = [k for k in GOAL_KINDS if by_kind[k]]
    if not kinds:
        raise HouseError("this house has no reachable GOAT goal")
    order = [kinds[int(i)] for i in rng.permutation(len(kinds))]
    seq: list[Goal] = []
    for k in range(subgoals):
        kind = order[k] if k < len(order) else kinds[int(rng.integers(len(kinds)))]
        pool = [g for g in by_kind[kind] if not seq or g.object_ids != seq[-1].object_ids]
        pool = pool or by_kind[kind]
        seq.append(pool[int(rng.integers(len(pool)))])
    start = sample_start(world, rng,
                         lambda x, y: world.distance_to_objects(x, y, seq[0].object_ids)[0])
    if start is None:
        raise HouseError(f"no start pose {MIN_START_DISTANCE}-{MAX_START_DISTANCE} m from the "
                         f"first GOAT subgoal in house {spec.seed}; try another episode index")
    pose, dist = start
    return GoatEpisode(spec.seed, int(index), goat_seed(spec.seed, int(index)), pose, tuple(seq),
                       dist)
