"""GOAT goals of a house: a category, a language description of one instance, an image.

Goals come from the house spec alone, so they are the same wherever they are
generated. A language goal names one instance by its colour word, its room
and its nearest neighbour ("the red chair next to the bed", "the plant in the
kitchen") and is kept only when :func:`resolve` finds exactly that instance
in the house. An image goal is a frame rendered from one of the instance's
viewpoints; this module picks the camera pose (facing the instance from a
viewpoint cell), the simulator renders it.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import Any

import numpy as np

from doraemon_replay.types import OBJECTNAV_CATEGORIES, Pose, Task
from doraemon_replay.vlm.perception import colour_name
from doraemon_replay.vlm.prompts import GOAL_IMAGE_TASK
from doraemon_replay.world.navworld import NavWorld
from doraemon_replay.world.spec import HouseSpec, ObjectSpec

GOAL_KINDS: tuple[str, ...] = ("category", "language", "image")
NEAR_GAP_M = 1.0  # "next to": footprints closer than this (centres less half their sizes)
IMAGE_VIEW_M = (0.9, 2.2)  # camera distance from the instance's centre for an image goal
IMAGE_INSTRUCTION = GOAL_IMAGE_TASK


@dataclass(frozen=True)
class Goal:
    """One goal: ``object_ids`` are every reachable instance for a category goal, the one
    instance for a language or image goal; ``view`` is an image goal's camera pose."""

    kind: str
    category: str
    text: str
    object_ids: tuple[int, ...]
    view: Pose | None = None

    @property
    def instance(self) -> bool:
        return self.kind != "category"

    def task(self) -> Task:
        """What the agent is told: the category, the description, or "the object shown in the
        goal image" (the category then only names the knowledge graph's fallback)."""
        if self.kind == "category":
            return Task(self.category)
        return Task(self.category, self.text if self.kind == "language" else IMAGE_INSTRUCTION)

    def to_dict(self) -> dict[str, Any]:
        return {"kind": self.kind, "category": self.category, "text": self.text,
                "object_ids": list(self.object_ids),
                "view": self.view.to_dict() if self.view is not None else None}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Goal:
        view = data.get("view")
        return cls(str(data["kind"]), str(data["category"]), str(data["text"]),
                   tuple(int(i) for i in data["object_ids"]),
                   Pose.from_dict(view) if isinstance(view, dict) else None)


def words(name: str) -> str:
    return name.replace("_", " ")


def instance_colour(obj: ObjectSpec) -> str:
    """The instance's colour word (older specs: read from its RGB colour)."""
    return obj.color_name or colour_name([255.0 * c for c in obj.color])


def _gap(a: ObjectSpec, b: ObjectSpec) -> float:
    """Centre distance less half of each footprint's mean side: near 0 when touching."""
    return math.hypot(a.x - b.x, a.y - b.y) - (a.size[0] + a.size[1]) / 4 - (b.size[0] + b.size[1]) / 4


def _room_type(spec: HouseSpec, obj: ObjectSpec) -> str | None:
    room = next((r for r in spec.rooms if r.id == obj.room), None) or spec.room_at(obj.x, obj.y)
    return room.type if room is not None else None


def _near(spec: HouseSpec, obj: ObjectSpec, category: str) -> bool:
    return any(o.id != obj.id and o.category == category and _gap(obj, o) <= NEAR_GAP_M
               for o in spec.objects)


@dataclass(frozen=True)
class Description:
    """The parts of a language goal; any of colour, room, near may be absent."""

    category: str
    colour: str | None = None
    room: str | None = None
    near: str | None = None

    def text(self) -> str:
        head = f"the {self.colour + ' ' if self.colour else ''}{words(self.category)}"
        if self.near:
            head += f" next to the {words(self.near)}"
        if self.room:
            head += f" in the {words(self.room)}"
        return head

    def matches(self, spec: HouseSpec, obj: ObjectSpec) -> bool:
        return (obj.category == self.category
                and (self.colour is None or instance_colour(obj) == self.colour)
                and (self.room is None or _room_type(spec, obj) == self.room)
                and (self.near is None or _near(spec, obj, self.near)))


_ROOMS_RE = "|".join(re.escape(words(r)) for r in sorted(
    {"bedroom", "bathroom", "kitchen", "living_room", "dining_room", "office", "hallway"}, key=len,
    reverse=True))


def parse_description(text: str, categories: list[str]) -> Description | None:
    """The description a language goal's text says (``None`` when it names no category)."""
    cats = "|".join(re.escape(words(c)) for c in sorted(categories, key=len, reverse=True))
    m = re.fullmatch(rf"the (?:(?P<colour>[a-z]+) )?(?P<cat>{cats})"
                     rf"(?: next to the (?P<near>{cats}))?(?: in the (?P<room>{_ROOMS_RE}))?",
                     text.strip().lower())
    if m is None:
        return None
    under = {words(c): c for c in categories}
    rooms = {words(r): r for r in ("bedroom", "bathroom", "kitchen", "living_room",
                                   "dining_room", "office", "hallway")}
    return Description(under[m["cat"]], m["colour"], rooms.get(m["room"] or ""),
                       under.get(m["near"] or ""))


def resolve(spec: HouseSpec, text: str) -> list[int]:
    """The ids of the instances a description fits, read back from its text alone."""
    desc = parse_description(text, sorted({o.category for o in spec.objects}))
    if desc is None:
        return []
    return [o.id for o in spec.objects if desc.matches(spec, o)]


def language_goal(spec: HouseSpec, obj: ObjectSpec, rng: np.random.Generator) -> Goal | None:
    """A description that fits ``obj`` and nothing else in the house (seeded choice among
    those that do), or ``None`` when none does."""
    colour = instance_colour(obj)
    room = _room_type(spec, obj)
    neighbours = sorted({o.category for o in spec.objects if o.id != obj.id
                         and o.category != obj.category and _gap(obj, o) <= NEAR_GAP_M})
    options = [Description(obj.category, colour=colour), Description(obj.category, room=room)]
    options += [Description(obj.category, colour=colour, room=room)]
    for near in neighbours:
        options += [Description(obj.category, near=near),
                    Description(obj.category, colour=colour, near=near)]
    unique = [d for d in options if (d.room is not None or d.colour is not None
                                     or d.near is not None)
              and [o.id for o in spec.objects if d.matches(spec, o)] == [obj.id]]
    if not unique:
        return None
    pick = unique[int(rng.integers(len(unique)))]
    return Goal("language", obj.category, pick.text(), (obj.id,))


def image_view(world: NavWorld, obj: ObjectSpec, rng: np.random.Generator) -> Pose | None:
    """A camera pose for an image goal: a viewpoint cell of ``obj`` at a comfortable distance,
    facing the instance's centre."""
    mask = world.viewpoints(obj.id)
    j, i = np.nonzero(mask)
    if len(j) == 0:
        return None
    xs, ys = world.grid.xs[i], world.grid.ys[j]
    d = np.hypot(xs - obj.x, ys - obj.y)
    ok = np.flatnonzero((d >= IMAGE_VIEW_M[0]) & (d <= IMAGE_VIEW_M[1]))
    pool = ok if len(ok) else np.argsort(-d)[: max(1, len(d) // 4)]
    k = int(pool[int(rng.integers(len(pool)))])
    x, y = float(xs[k]), float(ys[k])
    yaw = math.atan2(obj.y - y, obj.x - x)
    return Pose(round(x, 4), round(y, 4), 0.0, round(yaw, 5))


def house_goals(world: NavWorld) -> list[Goal]:
    """Every goal of a house, by kind then instance: one category goal per ObjectNav category
    present and reachable, one language and one image goal per reachable instance (where a
    unique description exists). Seeded by the house seed alone."""
    spec = world.spec
    rng = np.random.default_rng(np.random.SeedSequence([int(spec.seed or 0), 0x60A7]))
    goals: list[Goal] = []
    instances: list[ObjectSpec] = []
    for cat in OBJECTNAV_CATEGORIES:
        reachable = [o for o in spec.objects_of(cat) if world.viewpoints(o.id).any()]
        if reachable:
            goals.append(Goal("category", cat, words(cat), tuple(o.id for o in reachable)))
            instances += reachable
    instances.sort(key=lambda o: o.id)
    for obj in instances:
        lang = language_goal(spec, obj, rng)
        if lang is not None:
            goals.append(lang)
    for obj in instances:
        view = image_view(world, obj, rng)
        if view is not None:
            goals.append(Goal("image", obj.category,
                              f"goal image of {words(obj.category)} #{obj.id}",
                              (obj.id,), view))
    return goals
