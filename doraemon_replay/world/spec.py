"""The serialisable house description: rooms, walls, doors and objects.

A :class:`HouseSpec` is plain data (JSON through :meth:`HouseSpec.to_json`).
The same spec always compiles to the same MuJoCo model and the same geometry.
Lengths are metres, angles radians, colours RGB in [0, 1].
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from typing import Any

from doraemon_replay.errors import InputError

SPEC_VERSION = 1

ROOM_TYPES: tuple[str, ...] = (
    "bedroom", "bathroom", "kitchen", "living_room", "dining_room", "office", "hallway",
)


@dataclass(frozen=True, slots=True)
class Room:
    id: int
    type: str
    x0: float
    y0: float
    x1: float
    y1: float

    @property
    def center(self) -> tuple[float, float]:
        return ((self.x0 + self.x1) / 2.0, (self.y0 + self.y1) / 2.0)

    @property
    def area(self) -> float:
        return (self.x1 - self.x0) * (self.y1 - self.y0)

    def contains(self, x: float, y: float) -> bool:
        return self.x0 <= x <= self.x1 and self.y0 <= y <= self.y1


@dataclass(frozen=True, slots=True)
class Wall:
    """A straight wall: its centre line from (x0, y0) to (x1, y1), axis-aligned."""

    x0: float
    y0: float
    x1: float
    y1: float
    thickness: float
    height: float


@dataclass(frozen=True, slots=True)
class Door:
    """An opening in the wall between two rooms, centred at (x, y)."""

    room_a: int
    room_b: int
    x: float
    y: float
    width: float
    axis: str  # "x" when the wall runs along x, "y" when it runs along y


@dataclass(frozen=True, slots=True)
class ObjectSpec:
    """One piece of furniture; ``size`` is the full footprint and height before yaw."""

    id: int
    category: str
    room: int | None
    x: float
    y: float
    yaw: float
    size: tuple[float, float, float]
    color: tuple[float, float, float]
    z: float = 0.0
    # The colour word a person would use for this instance (GOAT's language goals); older
    # specs have none and the word is then read from ``color``.
    color_name: str | None = None


@dataclass(frozen=True)
class HouseSpec:
    """A whole house. ``source`` is ``generated`` or ``mjcf`` (a user's own model)."""

    seed: int | None
    rooms: tuple[Room, ...]
    walls: tuple[Wall, ...]
    doors: tuple[Door, ...]
    objects: tuple[ObjectSpec, ...]
    bounds: tuple[float, float, float, float]  # xmin, ymin, xmax, ymax
    wall_height: float = 2.5
    source: str = "generated"
    attempt: int = 0
    mjcf_path: str | None = None
    version: int = SPEC_VERSION
    extra: dict[str, Any] = field(default_factory=dict)

    def object(self, object_id: int) -> ObjectSpec:
        for obj in self.objects:
            if obj.id == object_id:
                return obj
        known = ", ".join(str(o.id) for o in self.objects)
        raise InputError(f"unknown object id {object_id}; this house has ids {known}")

    def categories(self) -> list[str]:
        """Categories present in the house, sorted."""
        return sorted({o.category for o in self.objects})

    def objects_of(self, category: str) -> list[ObjectSpec]:
        return [o for o in self.objects if o.category == category]

    def room_at(self, x: float, y: float) -> Room | None:
        for room in self.rooms:
            if room.contains(x, y):
                return room
        return None

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    def to_json(self) -> str:
        """Canonical JSON (sorted keys, compact): equal specs give equal bytes."""
        return json.dumps(self.to_dict(), sort_keys=True, separators=(",", ":"))

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> HouseSpec:
        try:
            version = int(data.get("version", SPEC_VERSION))
            if version > SPEC_VERSION:
                raise InputError(
                    f"house spec version {version} is newer than this toolkit reads "
                    f"({SPEC_VERSION}); upgrade doraemon-replay"
                )
            return cls(
                seed=data.get("seed"),
                rooms=tuple(Room(**r) for r in data["rooms"]),
                walls=tuple(Wall(**w) for w in data["walls"]),
                doors=tuple(Door(**d) for d in data["doors"]),
                objects=tuple(
                    ObjectSpec(**{**o, "size": tuple(o["size"]), "color": tuple(o["color"])})
                    for o in data["objects"]
                ),
                bounds=tuple(data["bounds"]),
                wall_height=float(data.get("wall_height", 2.5)),
                source=str(data.get("source", "generated")),
                attempt=int(data.get("attempt", 0)),
                mjcf_path=data.get("mjcf_path"),
                version=version,
                extra=dict(data.get("extra", {})),
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise InputError(f"not a valid house spec: {exc}") from None

    @classmethod
    def from_json(cls, text: str) -> HouseSpec:
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise InputError(f"house spec is not JSON: {exc}") from None
        if not isinstance(data, dict):
            raise InputError("house spec must be a JSON object")
        return cls.from_dict(data)
