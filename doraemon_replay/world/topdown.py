"""A top-down map image of a house (OpenCV drawing, deterministic bytes for a given spec)."""

from __future__ import annotations

import math

import cv2
import numpy as np

from doraemon_replay.world.parts import Part, house_parts
from doraemon_replay.world.spec import HouseSpec


def _to_px(x: float, y: float, bounds: tuple[float, float, float, float], scale: float,
           height: int) -> tuple[int, int]:
    return (round((x - bounds[0]) * scale), round(height - 1 - (y - bounds[1]) * scale))


def _bgr(rgba: tuple[float, ...]) -> tuple[int, int, int]:
    return (round(rgba[2] * 255), round(rgba[1] * 255), round(rgba[0] * 255))


def _part_polygon(p: Part, bounds: tuple[float, float, float, float], scale: float,
                  height: int) -> np.ndarray:
    c, s = math.cos(p.yaw), math.sin(p.yaw)
    hx, hy = p.half[0], p.half[1]
    pts = []
    for lx, ly in ((-hx, -hy), (hx, -hy), (hx, hy), (-hx, hy)):
        pts.append(_to_px(p.x + c * lx - s * ly, p.y + s * lx + c * ly, bounds, scale, height))
    return np.array(pts, dtype=np.int32)


def render_topdown(spec: HouseSpec, *, parts: list[Part] | None = None, scale: float = 50.0,
                   labels: bool = True, path: np.ndarray | None = None,
                   goal_ids: tuple[int, ...] = ()) -> np.ndarray:
    """A BGR image of the house seen from above; ``path`` is an optional ``(N, 2)`` trajectory.

    ``parts`` defaults to the generated house's primitives; pass them for an MJCF scene.
    """
    b = spec.bounds
    width = math.ceil((b[2] - b[0]) * scale)
    height = math.ceil((b[3] - b[1]) * scale)
    img = np.full((height, width, 3), 255, dtype=np.uint8)
    parts = house_parts(spec) if parts is None else parts
    order = {"floor": 0, "object": 1, "wall": 2}
    # Door frames hang over the openings: seen from above, a doorway stays open.
    for p in sorted((q for q in parts if q.kind in order), key=lambda q: (order[q.kind],
                                                                            q.z + q.half[2])):
        color = _bgr(p.rgba)
        if p.shape == "box":
            poly = _part_polygon(p, b, scale, height)
            cv2.fillPoly(img, [poly], color, lineType=cv2.LINE_8)
            if p.kind == "wall":
                cv2.fillPoly(img, [poly], (60, 60, 60), lineType=cv2.LINE_8)
        else:
            cv2.circle(img, _to_px(p.x, p.y, b, scale, height), max(1, round(p.half[0] * scale)),
                       color, -1, lineType=cv2.LINE_8)
    for obj in spec.objects:
        if obj.id in goal_ids:
            cx, cy = _to_px(obj.x, obj.y, b, scale, height)
            r = round(max(obj.size[0], obj.size[1]) * scale * 0.7)
            cv2.circle(img, (cx, cy), r, (0, 0, 255), 2, lineType=cv2.LINE_8)
    if path is not None and len(path) > 1:
        pts = np.array([_to_px(float(x), float(y), b, scale, height) for x, y in path], np.int32)
        cv2.polylines(img, [pts], False, (255, 80, 0), 2, lineType=cv2.LINE_8)
        cv2.circle(img, tuple(pts[0]), 5, (0, 160, 0), -1, lineType=cv2.LINE_8)
        cv2.circle(img, tuple(pts[-1]), 5, (0, 0, 200), -1, lineType=cv2.LINE_8)
    if labels:
        font = cv2.FONT_HERSHEY_SIMPLEX
        for room in spec.rooms:
            x, y = _to_px(room.x0 + 0.15, room.y1 - 0.15, b, scale, height)
            cv2.putText(img, room.type.replace("_", " "), (x, y + 12), font, 0.4, (40, 40, 40), 1,
                        cv2.LINE_8)
        for obj in spec.objects:
            x, y = _to_px(obj.x, obj.y, b, scale, height)
            cv2.putText(img, f"{obj.id}:{obj.category}", (x - 20, y + 4), font, 0.3, (0, 0, 0), 1,
                        cv2.LINE_8)
    return img
