"""The map stage: a true top-down map of the house, the path, the robot and the AORI grid.

The map is 2D (``map/*``, metres, y negated so that +y points up on screen);
the 3D scene (``world/*``) holds the house boxes, the robot and the path for
the 3D tab. Everything that accumulates (the path, the AORI visit counts) is
logged in bounded pieces that are rewritten only while they change: a step
costs the same at step 5 000 as at step 5, and so does the recording.

Entities: ``map/house/walls``, ``map/house/objects``, ``map/house/targets``
(magenta, labelled), ``map/trajectory/NNNN`` (one strip per
:data:`PATH_PIECE` steps), ``map/robot`` and ``map/robot/heading``,
``map/aori_grid/X_Y`` (position-AORI visits, an image per tile of :data:`TILE`
cells);
``world/house/walls`` (outlines) and ``objects``, ``world/robot``, ``world/trajectory/NNNN``.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from doraemon_replay.numeric.metrics import AoriPosition
from doraemon_replay.viz.bundles import StepBundle
from doraemon_replay.world.parts import Part, house_parts
from doraemon_replay.world.spec import HouseSpec

PATH_PIECE = 64  # steps per trajectory strip
TILE = 10  # AORI grid cells per tile side
ROBOT = (30, 90, 230)
TARGET = (230, 0, 230)
WALL = (90, 90, 90)


def xy(x: float, y: float) -> list[float]:
    """World metres to map coordinates (the 2D view draws +y downwards)."""
    return [float(x), -float(y)]


def footprint(part: Part) -> list[list[float]]:
    """A part's outline on the floor, closed, in map coordinates."""
    hx, hy = part.half[0], part.half[1]
    if part.shape == "box":
        c, s = math.cos(part.yaw), math.sin(part.yaw)
        corners = [(-hx, -hy), (hx, -hy), (hx, hy), (-hx, hy)]
        pts = [xy(part.x + c * u - s * v, part.y + s * u + c * v) for u, v in corners]
    else:
        pts = [xy(part.x + hx * math.cos(a), part.y + hx * math.sin(a))
               for a in np.linspace(0.0, 2 * math.pi, 12, endpoint=False)]
    return [*pts, pts[0]]


class MapStage:
    def __init__(self, rr: Any, rec: Any, prefix: str, house: dict[str, Any] | None,
                 goals: set[int], position_aori: AoriPosition | None) -> None:
        self.rr, self.rec, self.p = rr, rec, prefix
        self.aori = position_aori
        self.piece: list[list[float]] = []
        self.piece_index = 0
        self.tiles: set[tuple[int, int]] = set()  # AORI tiles placed so far
        if house:
            self._house(HouseSpec.from_dict(house), goals)

    def _house(self, spec: HouseSpec, goals: set[int]) -> None:
        rr, rec, p = self.rr, self.rec, self.p
        names = {o.id: o.category for o in spec.objects}
        walls, objects, colors, labels, targets, target_labels = [], [], [], [], [], []
        boxes: dict[str, dict[str, list[Any]]] = {
            kind: {"centers": [], "half_sizes": [], "quaternions": [], "colors": []}
            for kind in ("walls", "objects")}
        for part in house_parts(spec):
            if part.kind == "floor":
                continue
            outline = footprint(part)
            if part.kind == "wall":
                walls.append(outline)
            elif part.owner in goals:
                targets.append(outline)
                target_labels.append(f"target {names.get(part.owner, '')} #{part.owner}")
            else:
                objects.append(outline)
                colors.append(tuple(int(255 * c) for c in part.rgba[:3]))
                labels.append(f"{names.get(part.owner, '')} #{part.owner}")
            box = boxes["walls" if part.kind == "wall" else "objects"]
            box["centers"].append([part.x, part.y, part.z])
            box["half_sizes"].append(list(part.half))
            box["quaternions"].append([0.0, 0.0, math.sin(part.yaw / 2), math.cos(part.yaw / 2)])
            box["colors"].append(WALL if part.kind == "wall" else TARGET if part.owner in goals
                                 else tuple(int(255 * c) for c in part.rgba[:3]))
        rec.log(f"{p}map/house/walls", rr.LineStrips2D(walls, colors=WALL, radii=0.04),
                static=True)
        if objects:
            rec.log(f"{p}map/house/objects", rr.LineStrips2D(
                objects, colors=colors, labels=labels, show_labels=False, radii=0.02), static=True)
        if targets:
            # one label per target object, on its first part
            shown = [lab if lab not in target_labels[:i] else "" for i, lab in
                     enumerate(target_labels)]
            rec.log(f"{p}map/house/targets", rr.LineStrips2D(
                targets, colors=TARGET, labels=shown, radii=0.03), static=True)
        # walls as outlines, so that the 3D tab sees into the rooms; furniture solid
        if boxes["walls"]["centers"]:
            rec.log(f"{p}world/house/walls", rr.Boxes3D(**boxes["walls"]), static=True)
        if boxes["objects"]["centers"]:
            rec.log(f"{p}world/house/objects", rr.Boxes3D(fill_mode="solid", **boxes["objects"]),
                    static=True)

    def step(self, b: StepBundle) -> None:
        rr, rec, p = self.rr, self.rec, self.p
        pose = b.record.pose
        after = b.record.pose_after or pose
        x, y, yaw = float(after.x), float(after.y), float(after.yaw)
        if len(self.piece) > PATH_PIECE:
            self.piece_index += 1
            self.piece = self.piece[-1:]  # the new strip starts where the last one ended
        self.piece.append(xy(pose.x, pose.y))
        strip = [*self.piece, xy(x, y)]
        name = f"{self.piece_index:04d}"
        rec.log(f"{p}map/trajectory/{name}", rr.LineStrips2D([strip], colors=ROBOT, radii=0.03))
        rec.log(f"{p}world/trajectory/{name}", rr.LineStrips3D(
            [[[u, -v, 0.02] for u, v in strip]], colors=ROBOT, radii=0.03))
        rec.log(f"{p}map/robot", rr.Points2D([xy(x, y)], radii=0.17, colors=ROBOT,
                                             labels=[f"step {b.step}"], show_labels=False))
        rec.log(f"{p}map/robot/heading", rr.Arrows2D(
            origins=[xy(x, y)], vectors=[[0.4 * math.cos(yaw), -0.4 * math.sin(yaw)]],
            colors=ROBOT, radii=0.03))
        rec.log(f"{p}world/robot", rr.Points3D([[x, y, 0.1]], radii=0.17, colors=ROBOT))
        self._aori_grid(x, y)

    def _aori_grid(self, x: float, y: float) -> None:
        """Redraw the tiles whose visit counts this step changed (the measure's own counts).

        A tile is a small RGBA image, one pixel per cell, placed by a transform: filled
        cells, drawn under everything else.
        """
        acc = self.aori
        if acc is None:
            return
        rr, rec, p, g, r = self.rr, self.rec, self.p, acc.grid, acc.cells_radius
        cx, cy = math.floor(x / g), math.floor(y / g)
        counts = acc.counts
        touched = {(ix // TILE, iy // TILE) for ix in range(cx - r, cx + r + 1)
                   for iy in range(cy - r, cy + r + 1) if (ix, iy) in counts}
        for tx, ty in sorted(touched):
            img = np.zeros((TILE, TILE, 4), np.uint8)
            for c in range(TILE):
                for row in range(TILE):
                    n = counts.get((tx * TILE + c, (ty + 1) * TILE - 1 - row), 0)
                    if n:
                        img[row, c] = (255, max(0, 190 - 45 * n), 0, min(255, 110 + 40 * n))
            entity = f"{p}map/aori_grid/{tx}_{ty}"
            if (tx, ty) not in self.tiles:
                self.tiles.add((tx, ty))
                # map coordinates of the tile's top-left corner (+y is down on the map)
                rec.log(entity, rr.Transform3D(translation=[tx * TILE * g, -(ty + 1) * TILE * g,
                                                            0.0], scale=[g, g, 1.0]),
                        static=True)
            rec.log(entity, rr.Image(img, color_model="RGBA", opacity=0.9, draw_order=-20.0))

    def finish(self) -> None:
        """Nothing to flush: each piece is written as it changes."""
