"""The exploration map: how often each floor cell has been seen along candidate rays."""

from __future__ import annotations

import math

import cv2
import numpy as np


class ExplorationMap:
    """Visit counts on a square grid centred on the episode's start position."""

    def __init__(self, origin: tuple[float, float], *, resolution: float = 0.01,
                 size_m: float = 50.0, thickness_m: float = 0.6, threshold: int = 3) -> None:
        self.res = resolution
        self.n = int(round(size_m / resolution))
        self.origin = (origin[0] - size_m / 2, origin[1] - size_m / 2)
        self.counts = np.zeros((self.n, self.n), dtype=np.uint8)
        self.thickness = max(1, int(round(thickness_m / resolution)))
        self.threshold = threshold

    def cell(self, x: float, y: float) -> tuple[int, int]:
        return (int(math.floor((y - self.origin[1]) / self.res)),
                int(math.floor((x - self.origin[0]) / self.res)))

    def count(self, x: float, y: float) -> int:
        j, i = self.cell(x, y)
        if 0 <= j < self.n and 0 <= i < self.n:
            return int(self.counts[j, i])
        return 0

    def explored(self, x: float, y: float) -> bool:
        return self.count(x, y) >= self.threshold

    def mark_rays(self, x: float, y: float, ends: list[tuple[float, float]]) -> None:
        """Count once every cell covered by the thick segments from (x, y) to each end."""
        if not ends:
            return
        pts = [(x, y), *ends]
        reach = max(math.hypot(ex - x, ey - y) for ex, ey in ends) + self.thickness * self.res
        j0, i0 = self.cell(x - reach, y - reach)
        j1, i1 = self.cell(x + reach, y + reach)
        j0, i0 = max(0, j0), max(0, i0)
        j1, i1 = min(self.n - 1, j1), min(self.n - 1, i1)
        if j1 <= j0 or i1 <= i0:
            return
        mask = np.zeros((j1 - j0 + 1, i1 - i0 + 1), dtype=np.uint8)
        cells = [self.cell(px, py) for px, py in pts]
        start = (cells[0][1] - i0, cells[0][0] - j0)
        for cj, ci in cells[1:]:
            cv2.line(mask, start, (ci - i0, cj - j0), 1, self.thickness, lineType=cv2.LINE_8)
        window = self.counts[j0:j1 + 1, i0:i1 + 1]
        np.add(window, mask, out=window, where=window < np.iinfo(np.uint8).max)
