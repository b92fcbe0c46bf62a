"""Occupancy grid inflated by the agent's radius, geodesic distances, and goal viewpoints.

A cell is navigable when the body centred at the cell centre keeps
``radius + margin`` from every footprint: the same test the motion code
applies, so the grid and the simulator agree. Geodesic distances come from
Dijkstra over 8-connected free cells (no corner cutting), and a point's
geodesic distance adds its exact offset to its cell centre, so it is never
shorter than the straight line.
"""

from __future__ import annotations

import math

import numpy as np
from scipy import ndimage
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from doraemon_replay.world.geometry import Obstacles2D

OCCLUDER_MIN_HEIGHT = 1.0  # m; lower furniture does not hide objects from a 1.5 m camera


class NavGrid:
    """Free cells of a house for a round body, with their connected components."""

    def __init__(self, obstacles: Obstacles2D, bounds: tuple[float, float, float, float], *,
                 radius: float, margin: float, resolution: float) -> None:
        self.obstacles = obstacles
        self.radius = radius
        self.margin = margin
        self.res = resolution
        xmin, ymin, xmax, ymax = bounds
        self.origin = (xmin, ymin)
        nx = max(1, math.ceil((xmax - xmin) / resolution))
        ny = max(1, math.ceil((ymax - ymin) / resolution))
        self.xs = xmin + resolution * (np.arange(nx) + 0.5)
        self.ys = ymin + resolution * (np.arange(ny) + 0.5)
        need = radius + margin
        self.clearance = obstacles.distance_grid(self.xs, self.ys, reach=need + resolution)
        self.free = self.clearance >= need
        self.labels, self.n_components = ndimage.label(self.free, structure=np.ones((3, 3)))
        sizes = np.bincount(self.labels.ravel())
        sizes[0] = 0
        self.main_label = int(np.argmax(sizes)) if self.n_components else 0
        self._graph: csr_matrix | None = None
        self._index: np.ndarray | None = None

    @property
    def shape(self) -> tuple[int, int]:
        return self.free.shape

    def cell_of(self, x: float, y: float) -> tuple[int, int] | None:
        """``(row, col)`` of the cell holding the point, or None outside the grid."""
        i = math.floor((x - self.origin[0]) / self.res)
        j = math.floor((y - self.origin[1]) / self.res)
        if 0 <= j < self.free.shape[0] and 0 <= i < self.free.shape[1]:
            return (j, i)
        return None

    def center(self, cell: tuple[int, int]) -> tuple[float, float]:
        return (float(self.xs[cell[1]]), float(self.ys[cell[0]]))

    def is_free(self, x: float, y: float) -> bool:
        """Exact test for a point (not its cell): the body fits there."""
        return bool(self.obstacles.distance(np.array([[x, y]]))[0] >= self.radius + self.margin)

    def in_main_component(self, x: float, y: float) -> bool:
        cell = self.cell_of(x, y)
        return cell is not None and self.labels[cell] == self.main_label

    def _build_graph(self) -> None:
        free = self.free
        ny, nx = free.shape
        index = -np.ones(free.shape, dtype=np.int64)
        index[free] = np.arange(int(free.sum()))
        fj, fi = np.nonzero(free)
        rows, cols, weights = [], [], []
        diag = self.res * math.sqrt(2.0)
        for dj, di, w in ((0, 1, self.res), (1, 0, self.res), (1, 1, diag), (1, -1, diag)):
            j2, i2 = fj + dj, fi + di
            ok = (j2 < ny) & (i2 >= 0) & (i2 < nx)
            ok[ok] = free[j2[ok], i2[ok]]
            if dj and di:  # a diagonal needs both orthogonal neighbours free: no corner cutting
                ok[ok] = free[j2[ok], fi[ok]] & free[fj[ok], i2[ok]]
            rows.append(index[fj[ok], fi[ok]])
            cols.append(index[j2[ok], i2[ok]])
            weights.append(np.full(int(ok.sum()), w))
        n = int(free.sum())
        r, c, wt = np.concatenate(rows), np.concatenate(cols), np.concatenate(weights)
        self._graph = csr_matrix((np.concatenate([wt, wt]), (np.concatenate([r, c]),
                                  np.concatenate([c, r]))), shape=(n, n))
        self._index = index

    def distance_field(self, sources: np.ndarray) -> np.ndarray:
        """Geodesic distance from every cell to the nearest source cell (a bool mask); inf if none."""
        if self._graph is None:
            self._build_graph()
        assert self._graph is not None and self._index is not None
        src = self._index[np.asarray(sources, dtype=bool) & self.free]
        field = np.full(self.free.shape, np.inf)
        if len(src) == 0:
            return field
        dist = dijkstra(self._graph, directed=False, indices=src, min_only=True)
        field[self.free] = dist
        return field

    def geodesic(self, x: float, y: float, field: np.ndarray) -> float:
        """Geodesic distance from a point to a field's sources (>= the straight line to them)."""
        cell = self.cell_of(x, y)
        if cell is None:
            return math.inf
        best = math.inf
        j0, i0 = cell
        for j in range(max(0, j0 - 1), min(self.free.shape[0], j0 + 2)):
            for i in range(max(0, i0 - 1), min(self.free.shape[1], i0 + 2)):
                if not self.free[j, i] or not math.isfinite(field[j, i]):
                    continue
                cx, cy = self.xs[i], self.ys[j]
                best = min(best, math.hypot(x - cx, y - cy) + float(field[j, i]))
        return best


def viewpoint_mask(grid: NavGrid, obstacles: Obstacles2D, owner: int, *,
                   radius: float = 1.0) -> np.ndarray:
    """Free cells within ``radius`` of object ``owner``'s footprint that see it.

    Seeing means the straight line from the cell centre to one of the object's
    part centres crosses no other footprint at least ``OCCLUDER_MIN_HEIGHT``
    tall (walls, cabinets, headboards).
    """
    target = obstacles.of_owner(owner)
    mask = np.zeros(grid.free.shape, dtype=bool)
    if len(target) == 0:
        return mask
    near = target.distance_grid(grid.xs, grid.ys, reach=radius + grid.res)
    cand = grid.free & (near <= radius) & (grid.labels == grid.main_label)
    j, i = np.nonzero(cand)
    if len(j) == 0:
        return mask
    pts = np.stack([grid.xs[i], grid.ys[j]], axis=1)
    aims = np.concatenate([target.boxes[:, :2], target.discs[:, :2]])
    x0, y0, x1, y1 = target.extent()
    occ = obstacles.subset(exclude_owner=owner, min_ztop=OCCLUDER_MIN_HEIGHT)
    # Only occluders near the object matter: keep those within the candidate region's reach.
    keep_b = _near_box(occ.boxes, (x0 - radius, y0 - radius, x1 + radius, y1 + radius))
    keep_d = _near_disc(occ.discs, (x0 - radius, y0 - radius, x1 + radius, y1 + radius))
    occ = Obstacles2D(occ.boxes[keep_b], occ.box_owner[keep_b], occ.box_ztop[keep_b],
                      occ.discs[keep_d], occ.disc_owner[keep_d], occ.disc_ztop[keep_d])
    seen = np.zeros(len(pts), dtype=bool)
    for aim in aims:
        todo = ~seen
        if not np.any(todo):
            break
        blocked = occ.segment_blocked(pts[todo], np.broadcast_to(aim, (int(todo.sum()), 2)))
        seen[np.flatnonzero(todo)[~blocked]] = True
    mask[j[seen], i[seen]] = True
    return mask


def _near_box(boxes: np.ndarray, rect: tuple[float, float, float, float]) -> np.ndarray:
    r = np.hypot(boxes[:, 2], boxes[:, 3])
    near: np.ndarray = ((boxes[:, 0] + r >= rect[0]) & (boxes[:, 0] - r <= rect[2])
                        & (boxes[:, 1] + r >= rect[1]) & (boxes[:, 1] - r <= rect[3]))
    return near


def _near_disc(discs: np.ndarray, rect: tuple[float, float, float, float]) -> np.ndarray:
    r = discs[:, 2]
    near: np.ndarray = ((discs[:, 0] + r >= rect[0]) & (discs[:, 0] - r <= rect[2])
                        & (discs[:, 1] + r >= rect[1]) & (discs[:, 1] - r <= rect[3]))
    return near
