"""A house's navigation facts: free space, goal viewpoints, geodesic fields, success.

Built from a spec and its footprints alone (no MuJoCo), so the same answers
come from the simulator, the episode generator and the tests.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np

from doraemon_replay.config import Config
from doraemon_replay.errors import HouseError
from doraemon_replay.world.geometry import Obstacles2D
from doraemon_replay.world.navgrid import NavGrid, viewpoint_mask
from doraemon_replay.world.parts import house_parts
from doraemon_replay.world.spec import HouseSpec


class NavWorld:
    """Lazily computed viewpoints and distance fields of one house under one config."""

    def __init__(self, spec: HouseSpec, obstacles: Obstacles2D, config: Config) -> None:
        self.spec = spec
        self.obstacles = obstacles
        self.config = config
        sim = config.sim
        self.grid = NavGrid(obstacles, spec.bounds, radius=sim.agent_radius,
                            margin=sim.clearance_margin, resolution=sim.grid_resolution)
        self._viewpoints: dict[int, np.ndarray] = {}
        self._fields: dict[tuple[str, int], np.ndarray] = {}

    def viewpoints(self, object_id: int) -> np.ndarray:
        """Bool mask of the goal viewpoints of one object."""
        if object_id not in self._viewpoints:
            self.spec.object(object_id)  # raises a clear error for an unknown id
            self._viewpoints[object_id] = viewpoint_mask(
                self.grid, self.obstacles, object_id, radius=self.config.success.viewpoint_radius)
        return self._viewpoints[object_id]

    def _object_sources(self, object_id: int) -> np.ndarray:
        if self.config.success.mode == "viewpoint":
            return self.viewpoints(object_id)
        foot = self.obstacles.of_owner(object_id)
        near = foot.distance_grid(self.grid.xs, self.grid.ys,
                                  reach=self.config.sim.agent_radius + 2 * self.grid.res)
        # The closest free cells to the footprint stand for "at the object".
        return self.grid.free & (near <= self.config.sim.agent_radius
                                 + self.config.sim.clearance_margin + 1.5 * self.grid.res)

    def field(self, object_id: int) -> np.ndarray:
        """Geodesic distance from every cell to the object's goal cells."""
        key = (self.config.success.mode, object_id)
        if key not in self._fields:
            self._fields[key] = self.grid.distance_field(self._object_sources(object_id))
        return self._fields[key]

    def goal_ids(self, category: str) -> list[int]:
        """Objects of a category that have at least one viewpoint."""
        ids = [o.id for o in self.spec.objects_of(category) if self.viewpoints(o.id).any()]
        if not ids:
            present = ", ".join(c for c in self.spec.categories())
            raise HouseError(f"target category {category!r} has no reachable object in this house "
                             f"(categories here: {present})")
        return ids

    def distance_to_goal(self, x: float, y: float, category: str) -> tuple[float, int | None]:
        """Geodesic distance to the nearest goal of a category and that object's id."""
        return self.distance_to_objects(x, y, self.goal_ids(category))

    def distance_to_objects(self, x: float, y: float,
                            object_ids: Sequence[int]) -> tuple[float, int | None]:
        """Geodesic distance to the nearest of these objects' goal cells and its id."""
        best, best_id = math.inf, None
        for oid in object_ids:
            d = self.grid.geodesic(x, y, self.field(oid))
            if d < best:
                best, best_id = d, oid
        return best, best_id

    def success(self, x: float, y: float, category: str,
                segmentation: np.ndarray | None) -> tuple[bool, int | None]:
        """The success rule: near a goal of the category and that very object visible."""
        return self.success_among(x, y, self.goal_ids(category), segmentation)

    def success_among(self, x: float, y: float, object_ids: Sequence[int],
                      segmentation: np.ndarray | None) -> tuple[bool, int | None]:
        """The success rule over these objects only (GOAT: an instance goal is one object, so
        another instance of its category is a failure)."""
        if segmentation is None:
            return False, None
        least = self.config.success.min_visible_pixels
        return self.success_seen(x, y, object_ids, lambda oid: int(
            np.count_nonzero(segmentation == oid)) >= least)

    def success_seen(self, x: float, y: float, object_ids: Sequence[int],
                     in_view: Callable[[int], bool]) -> tuple[bool, int | None]:
        """The success rule with the view check given: the first of ``object_ids`` within
        ``success.distance`` (geodesic) of ``(x, y)`` that ``in_view`` says the final frame
        shows. The simulator asks its segmentation (:meth:`success_among`), the evaluators
        the log's frames, so a recording and its evaluation judge by one rule."""
        cfg = self.config.success
        for oid in object_ids:
            d = self.grid.geodesic(x, y, self.field(oid))
            if d > cfg.distance:
                continue
            if in_view(oid):
                return True, oid
        return False, None


def offline_world(spec: HouseSpec, config: Config) -> NavWorld:
    """The navigation facts of a generated house from its spec alone (no MuJoCo): the
    obstacles the simulator builds from the same parts. An MJCF house needs its model."""
    if spec.source == "mjcf":
        raise HouseError("an MJCF house's obstacles come from its model (MuJoCo); "
                         "its spec alone does not give them")
    obstacles = Obstacles2D.from_parts(house_parts(spec), body_height=config.sim.agent_height)
    return NavWorld(spec, obstacles, config)
