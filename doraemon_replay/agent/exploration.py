"""The exploration map: how often each floor cell has been seen along candidate rays."""

from __future__ import annotations

import math

import cv2
import numpy as np

TILE = 256  # cells per side of one stored tile


class ExplorationMap:
    """Visit counts on a square grid centred on the episode's start position.

    The grid (5 000 x 5 000 cells by default) is stored as tiles made on first touch: an
    episode sees a few square metres of it, and zeroing 25 MB at every reset cost more
    than the whole step.
    """

    def __init__(self, origin: tuple[float, float], *, resolution: float = 0.01,
                 size_m: float = 50.0, thickness_m: float = 0.6, threshold: int = 3) -> None:
        self.res = resolution
        self.n = int(round(size_m / resolution))
        self.origin = (origin[0] - size_m / 2, origin[1] - size_m / 2)
        self.tiles: dict[tuple[int, int], np.ndarray] = {}
        self.thickness = max(1, int(round(thickness_m / resolution)))
        self.threshold = threshold

    @property
    def counts(self) -> np.ndarray:
        """The whole grid as one array (a copy: for inspection, not for the hot path)."""
        out = np.zeros((self.n, self.n), dtype=np.uint8)
        for (tj, ti), tile in self.tiles.items():
            j, i = tj * TILE, ti * TILE
            out[j:j + TILE, i:i + TILE] = tile[:self.n - j, :self.n - i]
        return out

    def cell(self, x: float, y: float) -> tuple[int, int]:
        return (int(math.floor((y - self.origin[1]) / self.res)),
                int(math.floor((x - self.origin[0]) / self.res)))

    def count(self, x: float, y: float) -> int:
        j, i = self.cell(x, y)
        if 0 <= j < self.n and 0 <= i < self.n:
            tile = self.tiles.get((j // TILE, i // TILE))
            return int(tile[j % TILE, i % TILE]) if tile is not None else 0
        return 0

    def explored(self, x: float, y: float) -> bool:
        return self.count(x, y) >= self.threshold

    def mark_rays(self, x: float, y: float, ends: list[tuple[float, float]]) -> None:
        """Count once every cell covered by the thick segments from (x, y) to each end."""
        if not ends:
            return
        reach = max(math.hypot(ex - x, ey - y) for ex, ey in ends) + self.thickness * self.res
        j0, i0 = self.cell(x - reach, y - reach)
        j1, i1 = self.cell(x + reach, y + reach)
        j0, i0 = max(0, j0), max(0, i0)
        j1, i1 = min(self.n - 1, j1), min(self.n - 1, i1)
        if j1 <= j0 or i1 <= i0:
            return
        # The cells of the start and of every end (``cell``'s formula, elementwise).
        pts = np.array([(x, y), *ends], dtype=np.float64)
        ci = np.floor((pts[:, 0] - self.origin[0]) / self.res).astype(np.int64)
        cj = np.floor((pts[:, 1] - self.origin[1]) / self.res).astype(np.int64)
        # Only the box around the segments (a thick line reaches thickness / 2 past them)
        # is drawn and added: the same cells as the square of side 2 * reach, a third of it.
        pad = self.thickness + 2
        j0 = max(j0, int(cj.min()) - pad)
        j1 = min(j1, int(cj.max()) + pad)
        i0 = max(i0, int(ci.min()) - pad)
        i1 = min(i1, int(ci.max()) + pad)
        if j1 < j0 or i1 < i0:  # every segment lies off the map
            return
        mask = np.zeros((j1 - j0 + 1, i1 - i0 + 1), dtype=np.uint8)
        # One open two-point polyline per ray: each is drawn as cv2.line draws a segment
        # (the same thick line with both ends capped), in one call for all of them.
        segments = np.empty((len(pts) - 1, 2, 2), dtype=np.int32)
        segments[:, 0, 0], segments[:, 0, 1] = ci[0] - i0, cj[0] - j0
        segments[:, 1, 0], segments[:, 1, 1] = ci[1:] - i0, cj[1:] - j0
        cv2.polylines(mask, list(segments), False, 1, self.thickness, lineType=cv2.LINE_8)
        for tj in range(j0 // TILE, j1 // TILE + 1):
            for ti in range(i0 // TILE, i1 // TILE + 1):
                a0, a1 = max(j0, tj * TILE), min(j1 + 1, (tj + 1) * TILE)
                b0, b1 = max(i0, ti * TILE), min(i1 + 1, (ti + 1) * TILE)
                part = mask[a0 - j0:a1 - j0, b0 - i0:b1 - i0]
                tile = self.tiles.get((tj, ti))
                if tile is None:
                    if not part.any():
                        continue
                    tile = self.tiles[(tj, ti)] = np.zeros((TILE, TILE), dtype=np.uint8)
                window = tile[a0 - tj * TILE:a1 - tj * TILE, b0 - ti * TILE:b1 - ti * TILE]
                # Counts saturate at 255: cv2.add is that add (part is 0 or 1), in place.
                cv2.add(window, part, dst=window)
