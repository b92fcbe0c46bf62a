"""2D footprints of the obstacles a body of the agent's height can touch, with signed distances.

The agent is an upright cylinder, so whether it touches a primitive depends
only on the primitive's horizontal footprint, provided the primitive's height
range overlaps the body's. Footprints are oriented rectangles (boxes) and
discs (cylinders, spheres); distances are vectorised over points.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from doraemon_replay.world.parts import Part


@dataclass(frozen=True)
class Obstacles2D:
    """Footprints: ``boxes`` (N, 5) rows cx, cy, hx, hy, yaw; ``discs`` (M, 3) rows cx, cy, r.

    ``*_owner`` holds the object id (0 for walls), ``*_ztop`` the top height.
    """

    boxes: np.ndarray
    box_owner: np.ndarray
    box_ztop: np.ndarray
    discs: np.ndarray
    disc_owner: np.ndarray
    disc_ztop: np.ndarray

    @classmethod
    def from_parts(cls, parts: Iterable[Part], *, body_height: float = 1.5,
                   floor_tol: float = 0.01) -> Obstacles2D:
        """Footprints of the parts whose height range overlaps ``(floor_tol, body_height)``."""
        boxes, bo, bz, discs, do, dz = [], [], [], [], [], []
        for p in parts:
            z0, z1 = p.z - p.half[2], p.z + p.half[2]
            if z1 <= floor_tol or z0 >= body_height:
                continue
            if p.shape == "box":
                boxes.append((p.x, p.y, p.half[0], p.half[1], p.yaw))
                bo.append(p.owner)
                bz.append(z1)
            else:
                discs.append((p.x, p.y, p.half[0]))
                do.append(p.owner)
                dz.append(z1)
        return cls(
            np.array(boxes, dtype=np.float64).reshape(-1, 5), np.array(bo, dtype=np.int64),
            np.array(bz, dtype=np.float64), np.array(discs, dtype=np.float64).reshape(-1, 3),
            np.array(do, dtype=np.int64), np.array(dz, dtype=np.float64),
        )

    def subset(self, *, exclude_owner: int | None = None, min_ztop: float = 0.0) -> Obstacles2D:
        """Footprints of other owners and at least ``min_ztop`` tall (occluders for visibility)."""
        kb = self.box_ztop >= min_ztop
        kd = self.disc_ztop >= min_ztop
        if exclude_owner is not None:
            kb &= self.box_owner != exclude_owner
            kd &= self.disc_owner != exclude_owner
        return Obstacles2D(self.boxes[kb], self.box_owner[kb], self.box_ztop[kb],
                           self.discs[kd], self.disc_owner[kd], self.disc_ztop[kd])

    def of_owner(self, owner: int) -> Obstacles2D:
        kb = self.box_owner == owner
        kd = self.disc_owner == owner
        return Obstacles2D(self.boxes[kb], self.box_owner[kb], self.box_ztop[kb],
                           self.discs[kd], self.disc_owner[kd], self.disc_ztop[kd])

    def __len__(self) -> int:
        return len(self.boxes) + len(self.discs)

    def extent(self) -> tuple[float, float, float, float]:
        """A bounding rectangle of every footprint: xmin, ymin, xmax, ymax."""
        corners = [np.zeros((0, 2))]
        if len(self.boxes):
            r = np.hypot(self.boxes[:, 2], self.boxes[:, 3])[:, None]
            corners += [self.boxes[:, :2] - r, self.boxes[:, :2] + r]
        if len(self.discs):
            r = self.discs[:, 2:3]
            corners += [self.discs[:, :2] - r, self.discs[:, :2] + r]
        pts = np.concatenate(corners)
        if len(pts) == 0:
            return (0.0, 0.0, 0.0, 0.0)
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        return (float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1]))

    def distance(self, points: np.ndarray) -> np.ndarray:
        """Signed distance from each ``(P, 2)`` point to the nearest footprint (negative inside)."""
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        best = np.full(len(pts), np.inf)
        if len(self.boxes):
            best = np.minimum(best, _box_distance(pts, self.boxes).min(axis=1))
        if len(self.discs):
            d = np.hypot(pts[:, None, 0] - self.discs[None, :, 0],
                         pts[:, None, 1] - self.discs[None, :, 1]) - self.discs[None, :, 2]
            best = np.minimum(best, d.min(axis=1))
        return best

    def distance_grid(self, xs: np.ndarray, ys: np.ndarray, *, reach: float) -> np.ndarray:
        """Signed distance on the grid ``ys x xs``, exact within ``reach`` of a footprint, inf beyond.

        Each footprint only touches the window of cells within ``reach`` of it,
        so the cost grows with the footprints' area, not with the grid's.
        """
        out = np.full((len(ys), len(xs)), np.inf)
        res_x = xs[1] - xs[0] if len(xs) > 1 else 1.0
        res_y = ys[1] - ys[0] if len(ys) > 1 else 1.0

        def window(cx: float, cy: float, rad: float) -> tuple[slice, slice]:
            i0 = max(0, int(np.floor((cx - rad - xs[0]) / res_x)))
            i1 = min(len(xs), int(np.ceil((cx + rad - xs[0]) / res_x)) + 1)
            j0 = max(0, int(np.floor((cy - rad - ys[0]) / res_y)))
            j1 = min(len(ys), int(np.ceil((cy + rad - ys[0]) / res_y)) + 1)
            return slice(j0, j1), slice(i0, i1)

        for row in self.boxes:
            sj, si = window(row[0], row[1], float(np.hypot(row[2], row[3])) + reach)
            if sj.stop <= sj.start or si.stop <= si.start:
                continue
            gx, gy = np.meshgrid(xs[si], ys[sj])
            d = _box_distance(np.stack([gx.ravel(), gy.ravel()], axis=1), row[None, :])[:, 0]
            out[sj, si] = np.minimum(out[sj, si], d.reshape(gx.shape))
        for row in self.discs:
            sj, si = window(row[0], row[1], row[2] + reach)
            if sj.stop <= sj.start or si.stop <= si.start:
                continue
            gx, gy = np.meshgrid(xs[si], ys[sj])
            d = np.hypot(gx - row[0], gy - row[1]) - row[2]
            out[sj, si] = np.minimum(out[sj, si], d)
        return out

    def segment_blocked(self, a: np.ndarray, b: np.ndarray, *, step: float = 0.05) -> np.ndarray:
        """For segment pairs ``a[i] -> b[i]`` (both ``(S, 2)``), whether any footprint cuts them."""
        a = np.asarray(a, dtype=np.float64).reshape(-1, 2)
        b = np.asarray(b, dtype=np.float64).reshape(-1, 2)
        if len(a) == 0 or len(self) == 0:
            return np.zeros(len(a), dtype=bool)
        n = max(2, int(np.ceil(np.max(np.hypot(*(b - a).T)) / step)) + 1)
        t = np.linspace(0.0, 1.0, n)[1:-1]
        pts = a[:, None, :] + t[None, :, None] * (b - a)[:, None, :]
        d = self.distance(pts.reshape(-1, 2)).reshape(len(a), len(t))
        blocked: np.ndarray = np.any(d < 0.0, axis=1)  # numpy types a reduction along an axis Any
        return blocked


def _box_distance(pts: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """``(P, N)`` signed distance from points to oriented rectangles (rows cx, cy, hx, hy, yaw)."""
    dx = pts[:, None, 0] - boxes[None, :, 0]
    dy = pts[:, None, 1] - boxes[None, :, 1]
    c, s = np.cos(boxes[:, 4]), np.sin(boxes[:, 4])
    lx = np.abs(c * dx + s * dy) - boxes[None, :, 2]
    ly = np.abs(-s * dx + c * dy) - boxes[None, :, 3]
    outside = np.hypot(np.maximum(lx, 0.0), np.maximum(ly, 0.0))
    inside = np.minimum(np.maximum(lx, ly), 0.0)
    signed: np.ndarray = outside + inside
    return signed
