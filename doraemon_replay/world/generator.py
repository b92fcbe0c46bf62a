"""Seeded procedural houses: a floor plan of 3 to 8 rooms, doors, and furniture by room priors.

The plan is a binary split of a rectangle; doors follow a random spanning tree
of the rooms' shared walls (plus a few extra), so every room is reachable by
construction, and the result is checked again on the navigation grid. A seed
whose attempt fails validation is retried with the next attempt number; the
attempt is part of the spec, so the same seed always gives the same house.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from doraemon_replay.errors import HouseError
from doraemon_replay.types import OBJECTNAV_CATEGORIES
from doraemon_replay.vlm.perception import colour_name
from doraemon_replay.world.geometry import Obstacles2D
from doraemon_replay.world.navgrid import NavGrid, viewpoint_mask
from doraemon_replay.world.parts import house_parts
from doraemon_replay.world.spec import Door, HouseSpec, ObjectSpec, Room, Wall

MAX_ATTEMPTS = 24
WALL_THICKNESS = 0.1
WALL_HEIGHT = 2.5
DOOR_WIDTH = 0.95
MIN_ROOM_SIDE = 2.6

# (width, depth, height) before jitter, and whether the object's back goes against a wall.
CATEGORY_SHAPES: dict[str, tuple[tuple[float, float, float], bool]] = {
    "bed": ((1.5, 2.0, 0.95), True),
    "sofa": ((1.9, 0.9, 0.85), True),
    "chair": ((0.46, 0.46, 0.92), False),
    "toilet": ((0.42, 0.68, 0.78), True),
    "tv_monitor": ((1.0, 0.40, 1.05), True),
    "plant": ((0.36, 0.36, 0.70), False),
    "table": ((1.2, 0.8, 0.75), False),
    "desk": ((1.2, 0.6, 0.75), True),
    "cabinet": ((0.8, 0.45, 1.6), True),
    "sink": ((0.6, 0.45, 0.92), True),
    "counter": ((1.8, 0.6, 0.92), True),
}

CATEGORY_COLORS: dict[str, tuple[float, float, float]] = {
    "bed": (0.25, 0.35, 0.75),
    "sofa": (0.20, 0.55, 0.35),
    "chair": (0.80, 0.25, 0.20),
    "toilet": (0.95, 0.95, 0.97),
    "tv_monitor": (0.08, 0.08, 0.10),
    "plant": (0.15, 0.60, 0.15),
    "table": (0.55, 0.38, 0.22),
    "desk": (0.45, 0.32, 0.20),
    "cabinet": (0.60, 0.50, 0.35),
    "sink": (0.85, 0.88, 0.90),
    "counter": (0.75, 0.70, 0.62),
}

# Per-instance base colours (the first is the category's usual one): two chairs of a house
# can then differ by name ("the red chair"), as GOAT's language goals need.
CATEGORY_PALETTES: dict[str, tuple[tuple[float, float, float], ...]] = {
    "chair": ((0.80, 0.25, 0.20), (0.20, 0.35, 0.80), (0.25, 0.65, 0.30), (0.85, 0.75, 0.20),
              (0.10, 0.10, 0.10), (0.92, 0.92, 0.92)),
    "sofa": ((0.20, 0.55, 0.35), (0.20, 0.35, 0.80), (0.75, 0.20, 0.20), (0.50, 0.50, 0.52)),
    "bed": ((0.25, 0.35, 0.75), (0.92, 0.92, 0.92), (0.75, 0.20, 0.25), (0.50, 0.25, 0.70)),
    "table": ((0.55, 0.38, 0.22), (0.92, 0.92, 0.92), (0.10, 0.10, 0.10)),
    "desk": ((0.45, 0.32, 0.20), (0.92, 0.92, 0.92), (0.10, 0.10, 0.10)),
    "cabinet": ((0.60, 0.50, 0.35), (0.92, 0.92, 0.92), (0.50, 0.50, 0.52)),
}

# Commonsense priors: (category, probability) per room type, placed in this order.
ROOM_FURNITURE: dict[str, tuple[tuple[str, float], ...]] = {
    "bedroom": (("bed", 1.0), ("cabinet", 0.6), ("chair", 0.35), ("plant", 0.3),
                ("tv_monitor", 0.25)),
    "bathroom": (("toilet", 1.0), ("sink", 0.9), ("plant", 0.15)),
    "kitchen": (("counter", 1.0), ("table", 0.6), ("chair", 0.6), ("plant", 0.25),
                ("cabinet", 0.4)),
    "living_room": (("sofa", 1.0), ("tv_monitor", 0.85), ("table", 0.6), ("plant", 0.6),
                    ("chair", 0.45), ("cabinet", 0.3)),
    "dining_room": (("table", 1.0), ("chair", 1.0), ("chair", 0.8), ("cabinet", 0.4),
                    ("plant", 0.45)),
    "office": (("desk", 1.0), ("chair", 0.9), ("tv_monitor", 0.6), ("cabinet", 0.5),
               ("plant", 0.4)),
    "hallway": (("plant", 0.4), ("cabinet", 0.3)),
}


@dataclass
class _Rect:
    x0: float
    y0: float
    x1: float
    y1: float

    @property
    def w(self) -> float:
        return self.x1 - self.x0

    @property
    def h(self) -> float:
        return self.y1 - self.y0


def generate_house(seed: int, *, agent_radius: float = 0.17, clearance_margin: float = 0.01,
                   grid_resolution: float = 0.05, viewpoint_radius: float = 1.0) -> HouseSpec:
    """The house for ``seed``: the first attempt that passes validation.

    Raises :class:`HouseError` when no attempt of the seed yields a valid house.
    """
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise HouseError(f"house seed must be a non-negative integer, got {seed!r}")
    last = ""
    for attempt in range(MAX_ATTEMPTS):
        rng = np.random.default_rng(np.random.SeedSequence([int(seed), attempt]))
        try:
            spec = _attempt(int(seed), attempt, rng)
            return validate_house(spec, agent_radius=agent_radius, margin=clearance_margin,
                                  resolution=grid_resolution, viewpoint_radius=viewpoint_radius)
        except _Retry as exc:
            last = str(exc)
    raise HouseError(f"house seed {seed} gave no valid house in {MAX_ATTEMPTS} attempts "
                     f"(last: {last}); try another seed")


class _Retry(Exception):
    pass


def _attempt(seed: int, attempt: int, rng: np.random.Generator) -> HouseSpec:
    n_rooms = int(rng.integers(3, 9))
    area = n_rooms * float(rng.uniform(11.0, 17.0))
    aspect = float(rng.uniform(1.0, 1.6))
    width = math.sqrt(area * aspect)
    depth = area / width
    rects = _split(_Rect(0.0, 0.0, round(width, 2), round(depth, 2)), n_rooms, rng)
    types = _room_types(rects, rng)
    rooms = tuple(
        Room(i + 1, t, round(r.x0, 3), round(r.y0, 3), round(r.x1, 3), round(r.y1, 3))
        for i, (r, t) in enumerate(zip(rects, types, strict=True))
    )
    doors = _doors(rooms, rng)
    walls = _walls(rooms, doors, width, depth)
    # Instance colours come from their own stream, so the layout stream above is untouched.
    colours = np.random.default_rng(np.random.SeedSequence([int(seed), attempt, 0xC0102]))
    objects = _furnish(rooms, doors, rng, colours)
    return HouseSpec(seed=seed, rooms=rooms, walls=walls, doors=doors, objects=objects,
                     bounds=(-0.2, -0.2, round(width + 0.2, 3), round(depth + 0.2, 3)),
                     wall_height=WALL_HEIGHT, attempt=attempt)


def _split(root: _Rect, n: int, rng: np.random.Generator) -> list[_Rect]:
    rects = [root]
    while len(rects) < n:
        order = sorted(range(len(rects)), key=lambda k: -rects[k].w * rects[k].h)
        for k in order:
            r = rects[k]
            vertical = r.w >= r.h
            side = r.w if vertical else r.h
            if side < 2 * MIN_ROOM_SIDE:
                continue
            lo, hi = MIN_ROOM_SIDE / side, 1.0 - MIN_ROOM_SIDE / side
            f = float(rng.uniform(max(lo, 0.35), min(hi, 0.65))) if lo < hi else 0.5
            cut = round((r.x0 + f * r.w) if vertical else (r.y0 + f * r.h), 2)
            a = _Rect(r.x0, r.y0, cut, r.y1) if vertical else _Rect(r.x0, r.y0, r.x1, cut)
            b = _Rect(cut, r.y0, r.x1, r.y1) if vertical else _Rect(r.x0, cut, r.x1, r.y1)
            rects[k:k + 1] = [a, b]
            break
        else:
            raise _Retry("rooms too small to split")
    return rects


def _room_types(rects: list[_Rect], rng: np.random.Generator) -> list[str]:
    n = len(rects)
    by_area = sorted(range(n), key=lambda k: rects[k].w * rects[k].h)
    types: list[str | None] = [None] * n
    types[by_area[0]] = "bathroom"
    types[by_area[-1]] = "living_room"
    pool = ["bedroom", "kitchen", "office", "dining_room", "bedroom", "hallway", "bathroom"]
    rest = [k for k in range(n) if types[k] is None]
    rng.shuffle(rest)
    for k, t in zip(rest, pool, strict=False):
        types[k] = t
    for k in range(n):
        if types[k] == "hallway" and max(rects[k].w, rects[k].h) < 1.6 * min(rects[k].w, rects[k].h):
            types[k] = "office"
    return [t or "bedroom" for t in types]


def _shared_edge(a: Room, b: Room) -> tuple[str, float, float, float] | None:
    """The wall two rooms share: (axis, coordinate, lo, hi), or None."""
    eps = 1e-6
    for xa, xb in ((a.x1, b.x0), (b.x1, a.x0)):
        if abs(xa - xb) < eps:
            lo, hi = max(a.y0, b.y0), min(a.y1, b.y1)
            if hi - lo > DOOR_WIDTH + 0.5:
                return ("y", xa, lo, hi)
    for ya, yb in ((a.y1, b.y0), (b.y1, a.y0)):
        if abs(ya - yb) < eps:
            lo, hi = max(a.x0, b.x0), min(a.x1, b.x1)
            if hi - lo > DOOR_WIDTH + 0.5:
                return ("x", ya, lo, hi)
    return None


def _doors(rooms: tuple[Room, ...], rng: np.random.Generator) -> tuple[Door, ...]:
    edges = []
    for i, a in enumerate(rooms):
        for b in rooms[i + 1:]:
            shared = _shared_edge(a, b)
            if shared:
                edges.append((a.id, b.id, shared))
    order = rng.permutation(len(edges))
    parent = {r.id: r.id for r in rooms}

    def find(k: int) -> int:
        while parent[k] != k:
            parent[k] = parent[parent[k]]
            k = parent[k]
        return k

    chosen = []
    for e in order.tolist():
        a, b, shared = edges[e]
        ra, rb = find(a), find(b)
        if ra != rb:
            parent[ra] = rb
            chosen.append(edges[e])
        elif rng.random() < 0.25:
            chosen.append(edges[e])
    if len({find(r.id) for r in rooms}) != 1:
        raise _Retry("rooms not connected by shared walls")
    doors = []
    for a, b, (axis, coord, lo, hi) in sorted(chosen, key=lambda e: (e[0], e[1])):
        margin = DOOR_WIDTH / 2 + 0.25
        pos = round(float(rng.uniform(lo + margin, hi - margin)), 3)
        x, y = (coord, pos) if axis == "y" else (pos, coord)
        doors.append(Door(a, b, round(x, 3), round(y, 3), DOOR_WIDTH, axis))
    return tuple(doors)


def _walls(rooms: tuple[Room, ...], doors: tuple[Door, ...], width: float,
           depth: float) -> tuple[Wall, ...]:
    lines: dict[tuple[str, float], list[tuple[float, float]]] = {}
    for r in rooms:
        for key, lo, hi in ((("y", r.x0), r.y0, r.y1), (("y", r.x1), r.y0, r.y1),
                            (("x", r.y0), r.x0, r.x1), (("x", r.y1), r.x0, r.x1)):
            lines.setdefault((key[0], round(key[1], 3)), []).append((lo, hi))
    walls = []
    for (axis, coord), spans in sorted(lines.items()):
        merged: list[list[float]] = []
        for lo, hi in sorted(spans):
            if merged and lo <= merged[-1][1] + 1e-6:
                merged[-1][1] = max(merged[-1][1], hi)
            else:
                merged.append([lo, hi])
        gaps = sorted(
            ((d.y if axis == "y" else d.x) - d.width / 2, (d.y if axis == "y" else d.x) + d.width / 2)
            for d in doors if d.axis == axis and abs((d.x if axis == "y" else d.y) - coord) < 1e-6
        )
        for lo, hi in merged:
            pieces = [[lo, hi]]
            for g0, g1 in gaps:
                nxt = []
                for p0, p1 in pieces:
                    if g1 <= p0 or g0 >= p1:
                        nxt.append([p0, p1])
                        continue
                    if g0 > p0:
                        nxt.append([p0, g0])
                    if g1 < p1:
                        nxt.append([g1, p1])
                pieces = nxt
            for p0, p1 in pieces:
                if p1 - p0 < 0.02:
                    continue
                # Shorten the ends that face a door so the opening keeps its width.
                s0 = p0 + (WALL_THICKNESS / 2 if any(abs(p0 - g1) < 1e-6 for _, g1 in gaps) else 0)
                s1 = p1 - (WALL_THICKNESS / 2 if any(abs(p1 - g0) < 1e-6 for g0, _ in gaps) else 0)
                if axis == "y":
                    walls.append(Wall(coord, round(s0, 3), coord, round(s1, 3), WALL_THICKNESS,
                                      WALL_HEIGHT))
                else:
                    walls.append(Wall(round(s0, 3), coord, round(s1, 3), coord, WALL_THICKNESS,
                                      WALL_HEIGHT))
    return tuple(walls)


def _footprint(cx: float, cy: float, w: float, d: float, yaw: float) -> tuple[float, ...]:
    if abs(math.sin(yaw)) > 0.5:
        w, d = d, w
    return (cx - w / 2, cy - d / 2, cx + w / 2, cy + d / 2)


def _overlap(a: tuple[float, ...], b: tuple[float, ...], gap: float) -> bool:
    return not (a[2] + gap <= b[0] or b[2] + gap <= a[0] or a[3] + gap <= b[1] or b[3] + gap <= a[1])


def _furnish(rooms: tuple[Room, ...], doors: tuple[Door, ...], rng: np.random.Generator,
             colours: np.random.Generator) -> tuple[ObjectSpec, ...]:
    keep_out: list[tuple[float, ...]] = []
    for dr in doors:  # keep the way through each door clear on both sides
        if dr.axis == "y":
            keep_out.append((dr.x - 0.8, dr.y - dr.width / 2 - 0.15, dr.x + 0.8, dr.y + dr.width / 2 + 0.15))
        else:
            keep_out.append((dr.x - dr.width / 2 - 0.15, dr.y - 0.8, dr.x + dr.width / 2 + 0.15, dr.y + 0.8))
    objects: list[ObjectSpec] = []
    next_id = 1
    for room in rooms:
        placed: list[tuple[tuple[float, ...], str]] = []
        for category, prob in ROOM_FURNITURE[room.type]:
            if rng.random() >= prob:
                continue
            (w0, d0, h0), on_wall = CATEGORY_SHAPES[category]
            jitter = rng.uniform(0.9, 1.12, size=3)
            w, d, h = (round(float(w0 * jitter[0]), 3), round(float(d0 * jitter[1]), 3),
                       round(float(h0 * jitter[2]), 3))
            if category == "plant":
                d = w
            spot = _place(room, category, (w, d), on_wall, placed, keep_out, rng)
            if spot is None:
                continue
            cx, cy, yaw, box = spot
            shade = rng.uniform(0.85, 1.15)
            palette = CATEGORY_PALETTES.get(category, (CATEGORY_COLORS[category],))
            base = palette[int(colours.integers(len(palette)))]
            red, green, blue = (round(float(min(1.0, c * shade)), 3) for c in base)
            color = (red, green, blue)
            objects.append(ObjectSpec(next_id, category, room.id, round(cx, 3), round(cy, 3),
                                      round(yaw, 6), (w, d, h), color,
                                      color_name=colour_name([255.0 * c for c in color])))
            placed.append((box, category))
            next_id += 1
    return tuple(objects)


def _place(room: Room, category: str, size: tuple[float, float], on_wall: bool,
           placed: list[tuple[tuple[float, ...], str]], keep_out: list[tuple[float, ...]],
           rng: np.random.Generator) -> tuple[float, float, float, tuple[float, ...]] | None:
    w, d = size
    inset = WALL_THICKNESS / 2 + 0.03
    x0, y0, x1, y1 = room.x0 + inset, room.y0 + inset, room.x1 - inset, room.y1 - inset
    anchors = [b for b, c in placed if c in ("table", "desk")]
    if on_wall:
        # Enumerate spots along every wall (in a seeded order): random tries miss narrow gaps.
        spots = []
        for side in range(4):  # back against the south, north, west or east wall
            yaw = [math.pi, 0.0, math.pi / 2, -math.pi / 2][side]
            lo, hi = (x0, x1) if side < 2 else (y0, y1)
            for t in np.arange(lo + w / 2, hi - w / 2 + 1e-9, 0.1):
                t = float(t)
                cx, cy = [(t, y0 + d / 2), (t, y1 - d / 2), (x0 + d / 2, t), (x1 - d / 2, t)][side]
                spots.append((cx, cy, yaw))
        for k in rng.permutation(len(spots)).tolist():
            cx, cy, yaw = spots[k]
            box = _footprint(cx, cy, w, d, yaw)
            if _fits(box, category, (x0, y0, x1, y1), placed, keep_out, 0.0):
                return cx, cy, yaw, box
        return None
    for _ in range(60):
        if category == "chair" and anchors and rng.random() < 0.8:
            t = anchors[int(rng.integers(len(anchors)))]
            side = int(rng.integers(4))
            tcx, tcy = (t[0] + t[2]) / 2, (t[1] + t[3]) / 2
            off = 0.05 + d / 2
            cx, cy = [(tcx, t[1] - off), (tcx, t[3] + off), (t[0] - off, tcy), (t[2] + off, tcy)][side]
            cx += float(rng.uniform(-0.15, 0.15))
            yaw = [math.pi, 0.0, math.pi / 2, -math.pi / 2][side]
            gap_pair = 0.02
        else:
            yaw = float(rng.integers(4)) * math.pi / 2
            fw, fd = (d, w) if abs(math.sin(yaw)) > 0.5 else (w, d)
            if x1 - x0 < fw + 0.1 or y1 - y0 < fd + 0.1:
                return None
            cx = float(rng.uniform(x0 + fw / 2, x1 - fw / 2))
            cy = float(rng.uniform(y0 + fd / 2, y1 - fd / 2))
            gap_pair = 0.0
        box = _footprint(cx, cy, w, d, yaw)
        if _fits(box, category, (x0, y0, x1, y1), placed, keep_out, gap_pair):
            return cx, cy, yaw, box
    return None


def _fits(box: tuple[float, ...], category: str, inner: tuple[float, float, float, float],
          placed: list[tuple[tuple[float, ...], str]], keep_out: list[tuple[float, ...]],
          gap_pair: float) -> bool:
    x0, y0, x1, y1 = inner
    if box[0] < x0 - 1e-6 or box[1] < y0 - 1e-6 or box[2] > x1 + 1e-6 or box[3] > y1 + 1e-6:
        return False
    if any(_overlap(box, k, 0.0) for k in keep_out):
        return False
    for other, other_cat in placed:
        pair = category == "chair" and other_cat in ("table", "desk")
        if _overlap(box, other, gap_pair if pair else 0.6):
            return False
    return True


def validate_house(spec: HouseSpec, *, agent_radius: float, margin: float, resolution: float,
                   viewpoint_radius: float) -> HouseSpec:
    """Check reachability and target viewpoints; drop targets no viewpoint sees.

    Raises ``_Retry`` (inside generation) when a room cannot be reached.
    """
    obstacles = Obstacles2D.from_parts(house_parts(spec))
    grid = NavGrid(obstacles, spec.bounds, radius=agent_radius, margin=margin, resolution=resolution)
    for room in spec.rooms:
        j0, i0 = grid.cell_of(room.x0 + 0.1, room.y0 + 0.1) or (0, 0)
        j1, i1 = grid.cell_of(room.x1 - 0.1, room.y1 - 0.1) or (0, 0)
        if not np.any(grid.labels[j0:j1 + 1, i0:i1 + 1] == grid.main_label):
            raise _Retry(f"room {room.id} ({room.type}) is not reachable")
    keep = []
    for obj in spec.objects:
        if obj.category in OBJECTNAV_CATEGORIES:
            if not viewpoint_mask(grid, obstacles, obj.id, radius=viewpoint_radius).any():
                continue
        keep.append(obj)
    present = {o.category for o in keep} & set(OBJECTNAV_CATEGORIES)
    if len(present) < 2:
        raise _Retry("fewer than two target categories have a viewpoint")
    if len(keep) != len(spec.objects):
        spec = HouseSpec(seed=spec.seed, rooms=spec.rooms, walls=spec.walls, doors=spec.doors,
                         objects=tuple(keep), bounds=spec.bounds, wall_height=spec.wall_height,
                         source=spec.source, attempt=spec.attempt)
    return spec
