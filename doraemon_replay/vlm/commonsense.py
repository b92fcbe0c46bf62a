"""A small commonsense table: where objects usually are and what they look like.

The stand-in VLM answers from it; it is common knowledge, not ground truth.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterable

USUAL_ROOMS: dict[str, tuple[str, ...]] = {
    "bed": ("bedroom",),
    "sofa": ("living_room",),
    "toilet": ("bathroom",),
    "tv_monitor": ("living_room", "bedroom", "office"),
    "plant": ("living_room", "office", "dining_room", "hallway"),
    "chair": ("dining_room", "office", "kitchen", "living_room"),
    "table": ("dining_room", "kitchen", "living_room"),
    "desk": ("office",),
    "cabinet": ("kitchen", "bedroom", "hallway"),
    "sink": ("bathroom", "kitchen"),
    "counter": ("kitchen",),
}

APPEARANCE: dict[str, tuple[str, ...]] = {
    "bed": ("large", "flat mattress", "headboard"),
    "sofa": ("long seat", "backrest", "armrests"),
    "toilet": ("white", "bowl", "tank"),
    "tv_monitor": ("black screen", "flat", "on a stand"),
    "plant": ("green leaves", "pot", "small"),
    "chair": ("seat", "four legs", "backrest"),
}

RELATED: dict[str, tuple[str, ...]] = {
    "bed": ("cabinet", "tv_monitor"),
    "sofa": ("tv_monitor", "table", "plant"),
    "toilet": ("sink",),
    "tv_monitor": ("sofa", "cabinet", "desk"),
    "plant": ("sofa", "table", "desk"),
    "chair": ("table", "desk"),
}


def room_votes(categories: Iterable[str]) -> Counter[str]:
    """Votes for room types from the objects in view (each object votes for its usual rooms)."""
    votes: Counter[str] = Counter()
    for cat in categories:
        rooms = USUAL_ROOMS.get(cat, ())
        for room in rooms:
            # typeshed types a Counter's counts int; these are fractions (most_common sorts them)
            votes[room] += 1.0 / len(rooms)  # type: ignore[assignment]
    return votes


def likely_room(categories: Iterable[str]) -> str | None:
    votes = room_votes(categories)
    if not votes:
        return None
    return sorted(votes.items(), key=lambda kv: (-kv[1], kv[0]))[0][0]


def target_likely_in(target: str, room: str | None) -> bool:
    return room is not None and room in USUAL_ROOMS.get(target, ())
