"""Primitive parts of walls, floors and furniture: the one recipe both MuJoCo and 2D geometry use.

The MuJoCo model compiles these parts into geoms, and the collision and
navigation code turns the same parts into 2D footprints, so what the agent
bumps into is exactly what the camera sees.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from doraemon_replay.world.spec import Door, HouseSpec, ObjectSpec, Wall

ROOM_FLOOR_COLORS: dict[str, tuple[float, float, float]] = {
    "bedroom": (0.78, 0.70, 0.60),
    "bathroom": (0.80, 0.86, 0.90),
    "kitchen": (0.85, 0.82, 0.70),
    "living_room": (0.70, 0.60, 0.48),
    "dining_room": (0.74, 0.64, 0.52),
    "office": (0.62, 0.64, 0.66),
    "hallway": (0.72, 0.72, 0.68),
}
WALL_COLOR = (0.92, 0.91, 0.88)
DOOR_FRAME_COLOR = (0.45, 0.30, 0.18)
# Door frames (the lintel over each opening) get segmentation ids from here on, so a
# detector can see a doorway in the image; furniture ids stay below.
DOOR_ID_BASE = 1000
DOOR_LINTEL_BOTTOM = 2.1  # m, above the body (1.5 m): it never blocks a move


@dataclass(frozen=True, slots=True)
class Part:
    """One primitive.

    ``half`` is (hx, hy, hz) for a box, (r, r, hz) for a cylinder, (r, r, r) for a sphere.
    """

    shape: str  # "box" | "cylinder" | "sphere"
    x: float
    y: float
    z: float
    half: tuple[float, float, float]
    yaw: float
    rgba: tuple[float, float, float, float]
    owner: int  # object id (DOOR_ID_BASE + i for door i's frame); 0 for walls and floors
    kind: str  # "wall" | "floor" | "object" | "door"


def _shade(color: tuple[float, float, float], f: float) -> tuple[float, float, float, float]:
    return (min(1.0, color[0] * f), min(1.0, color[1] * f), min(1.0, color[2] * f), 1.0)


def object_parts(obj: ObjectSpec) -> list[Part]:
    """The primitives of one object, in world coordinates. Local +y is the object's back."""
    sx, sy, sz = obj.size
    c, s = math.cos(obj.yaw), math.sin(obj.yaw)
    base = obj.color
    local: list[tuple[str, float, float, float, tuple[float, float, float], float]] = []

    def box(x: float, y: float, z0: float, z1: float, hx: float, hy: float, f: float = 1.0) -> None:
        local.append(("box", x, y, (z0 + z1) / 2, (hx, hy, (z1 - z0) / 2), f))

    def cyl(x: float, y: float, z0: float, z1: float, r: float, f: float = 1.0) -> None:
        local.append(("cylinder", x, y, (z0 + z1) / 2, (r, r, (z1 - z0) / 2), f))

    hx, hy = sx / 2, sy / 2
    cat = obj.category
    if cat == "bed":
        box(0, 0, 0.0, 0.40, hx, hy)
        box(0, -0.05, 0.40, 0.55, hx - 0.03, hy - 0.08, 1.35)
        box(0, hy - 0.04, 0.0, sz, hx, 0.04, 0.8)
    elif cat == "sofa":
        box(0, -0.1, 0.0, 0.42, hx - 0.18, hy - 0.1)
        box(0, hy - 0.12, 0.0, sz, hx, 0.12, 0.85)
        box(-hx + 0.09, 0, 0.0, 0.62, 0.09, hy, 0.9)
        box(hx - 0.09, 0, 0.0, 0.62, 0.09, hy, 0.9)
    elif cat == "chair":
        box(0, 0, 0.42, 0.47, hx, hy)
        for lx in (-hx + 0.03, hx - 0.03):
            for ly in (-hy + 0.03, hy - 0.03):
                cyl(lx, ly, 0.0, 0.42, 0.022, 0.6)
        box(0, hy - 0.025, 0.47, sz, hx, 0.025, 0.85)
    elif cat in ("table", "desk"):
        box(0, 0, sz - 0.04, sz, hx, hy)
        for lx in (-hx + 0.04, hx - 0.04):
            for ly in (-hy + 0.04, hy - 0.04):
                box(lx, ly, 0.0, sz - 0.04, 0.025, 0.025, 0.6)
    elif cat == "toilet":
        r = min(hx, hy * 0.6)
        cyl(0, -hy + r, 0.0, 0.40, r)
        box(0, hy - 0.1, 0.0, sz, hx, 0.1, 0.95)
    elif cat == "tv_monitor":
        box(0, 0, 0.0, 0.45, hx, hy, 0.55)
        box(0, hy * 0.3, 0.48, sz, hx * 0.92, 0.03)
        box(0, hy * 0.3, 0.45, 0.48, 0.08, 0.05, 0.7)
    elif cat == "plant":
        r = hx
        cyl(0, 0, 0.0, 0.30, r * 0.65, 0.55)
        local.append(("sphere", 0.0, 0.0, 0.30 + r * 0.9, (r, r, r), 1.0))
    elif cat == "sink":
        box(0, 0, 0.0, 0.80, hx, hy, 0.8)
        box(0, -0.03, 0.80, sz, hx - 0.06, hy - 0.08, 1.25)
    else:  # cabinet, counter and any other box-like category
        box(0, 0, 0.0, sz, hx, hy)
    parts = []
    for shape, lx, ly, z, half, f in local:
        wx = obj.x + c * lx - s * ly
        wy = obj.y + s * lx + c * ly
        parts.append(Part(shape, wx, wy, obj.z + z, half, obj.yaw, _shade(base, f), obj.id, "object"))
    return parts


def wall_part(wall: Wall) -> Part:
    length = math.hypot(wall.x1 - wall.x0, wall.y1 - wall.y0)
    yaw = math.atan2(wall.y1 - wall.y0, wall.x1 - wall.x0)
    half = (length / 2 + wall.thickness / 2, wall.thickness / 2, wall.height / 2)
    return Part("box", (wall.x0 + wall.x1) / 2, (wall.y0 + wall.y1) / 2, wall.height / 2, half, yaw,
                (*WALL_COLOR, 1.0), 0, "wall")


def house_parts(spec: HouseSpec) -> list[Part]:
    """Every primitive of a generated house: room floors, walls, then objects by id."""
    parts: list[Part] = []
    for room in spec.rooms:
        color = ROOM_FLOOR_COLORS.get(room.type, (0.7, 0.7, 0.7))
        parts.append(Part("box", (room.x0 + room.x1) / 2, (room.y0 + room.y1) / 2, -0.01,
                          ((room.x1 - room.x0) / 2, (room.y1 - room.y0) / 2, 0.01), 0.0,
                          (*color, 1.0), 0, "floor"))
    parts.extend(wall_part(w) for w in spec.walls)
    for obj in sorted(spec.objects, key=lambda o: o.id):
        parts.extend(object_parts(obj))
    thickness = spec.walls[0].thickness if spec.walls else 0.1
    for i, door in enumerate(spec.doors):
        parts.append(door_lintel(door, i, thickness, spec.wall_height))
    return parts


def door_lintel(door: Door, index: int, thickness: float, wall_height: float) -> Part:
    """The frame over door ``index``'s opening: what makes a doorway visible to a detector."""
    hz = (wall_height - DOOR_LINTEL_BOTTOM) / 2
    half = ((thickness / 2, door.width / 2, hz) if door.axis == "y"
            else (door.width / 2, thickness / 2, hz))
    return Part("box", door.x, door.y, DOOR_LINTEL_BOTTOM + hz, half, 0.0,
                (*DOOR_FRAME_COLOR, 1.0), DOOR_ID_BASE + index, "door")


def detector_labels(spec: HouseSpec) -> dict[int, str]:
    """The detector's classes for this house's segmentation ids: every object's category and
    ``doorway`` for each door frame."""
    labels = {o.id: o.category for o in spec.objects}
    labels.update({DOOR_ID_BASE + i: "doorway" for i in range(len(spec.doors))})
    return labels
