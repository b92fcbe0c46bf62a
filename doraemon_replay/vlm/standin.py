"""The offline stand-in VLM: answers from the request alone, with a seeded error model.

It reads what a VLM reads: the prompt text (each Exec stage is driven by its
section of the prompt: the knowledge graph, the memory lines, the arrows) and,
for each image, its *perception* (:mod:`doraemon_replay.vlm.perception`: the
instances a detector would see, with colour, area, centroid and near depth,
and where each arrow's numbered label sits). It never sees the house plan,
a door out of view or the position of anything unseen. Remove a section of
the prompt (an ablation, a smaller TopK) and the reasoning that needed it is
gone.

Its answers are VLM-like text (a short reasoning, then the JSON) so the parser
runs unchanged. Its errors (missed small objects, confused look-alikes, early
stop votes, wrong arrows, broken answers) are drawn from a generator seeded by
the request's cache key, so the same request always gets the same answer and
replay stays exact; every answer lists the errors injected into it. It is
**not** a VLM: logs say ``standin:<profile>`` and its numbers are never a
model's.
"""

from __future__ import annotations

import hashlib
import json
import math
import re
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from doraemon_replay.config import StandinConfig, VlmConfig, standin_label
from doraemon_replay.vlm.commonsense import (
    APPEARANCE,
    RELATED,
    USUAL_ROOMS,
    likely_room,
)
from doraemon_replay.vlm.keys import base_payload, canonical
from doraemon_replay.vlm.perception import DOORWAY
from doraemon_replay.vlm.prompts import GOAL_IMAGE_TASK
from doraemon_replay.vlm.types import Source, VlmRequest, VlmResponse

STANDIN_VERSION = 1
STOP_NEAR_M = 1.2  # "within about one metre", by the stand-in's own depth estimate
MEMORY_REACHED_M = 1.0  # a memory this close is where the agent already is
BEHIND_DEG = 100.0  # a bearing further round than this is behind: turn around

# Look-alikes a detector confuses (each way).
CONFUSABLE: dict[str, tuple[str, ...]] = {
    "chair": ("sofa",), "sofa": ("chair", "bed"), "bed": ("sofa",),
    "tv_monitor": ("cabinet",), "cabinet": ("tv_monitor", "counter"),
    "counter": ("cabinet", "table"), "table": ("desk", "counter"), "desk": ("table",),
    "toilet": ("sink",), "sink": ("toilet",), "plant": (),
}

_ARROW_LINE = re.compile(r"^(\d+): (-?[\d.]+) m, (-?[\d.]+) deg( \(explored\))?$")
_MEMORY_LINE = re.compile(
    r"^- (?P<caption>.*) \((?P<dist>[\d.]+) m away, bearing (?P<bearing>-?[\d.]+) deg, "
    r"(?P<ago>\d+) steps ago, relevance (?P<rel>[\d.]+)\)$")


def standin_model(cfg: VlmConfig) -> str:
    """The model string (part of every cache key): version and profile."""
    return f"standin-{STANDIN_VERSION}:{standin_label(cfg)}"


def _tokens(text: str) -> int:
    return max(1, len(text.split()))


def _words(category: str) -> str:
    return category.replace("_", " ")


@dataclass
class _Draws:
    """The request's own random stream and the errors injected from it."""

    rng: np.random.Generator
    injected: list[dict[str, str]] = field(default_factory=list)

    def hit(self, rate: float) -> bool:
        u = float(self.rng.random())  # always drawn, so later draws do not shift with rates
        return rate > 0 and u < rate

    def note(self, kind: str, detail: str) -> None:
        self.injected.append({"kind": kind, "detail": detail})


@dataclass(frozen=True)
class _Prompt:
    """The parts of a prompt the stand-in reasons over."""

    target: str
    rooms: tuple[str, ...]
    related: tuple[str, ...]
    memory: tuple[dict[str, Any], ...]
    arrows: tuple[dict[str, Any], ...]
    staged: bool  # the six-stage Exec prompt (ventral stream on)


def _section(lines: list[str], heading: str) -> list[str]:
    try:
        i = lines.index(heading)
    except ValueError:
        return []
    out = []
    for line in lines[i + 1:]:
        if not line.strip():
            break
        out.append(line)
    return out


def parse_prompt(prompt: str) -> _Prompt:
    lines = prompt.splitlines()
    target = ""
    for line in lines:
        if line.startswith("Task: find "):
            target = line[len("Task: find "):].split(".\n")[0].rstrip(".").strip()
            break
    graph = _section(lines, "What is known about the target:")
    rooms: tuple[str, ...] = ()
    related: tuple[str, ...] = ()
    for line in graph:
        if line.startswith("usually in: "):
            rooms = tuple(r.strip() for r in line[len("usually in: "):].split(",") if r.strip())
        elif line.startswith("often near: "):
            related = tuple(r.strip() for r in line[len("often near: "):].split(",") if r.strip())
    memory = []
    for line in _section(lines, "Relevant memory (most relevant first):"):
        m = _MEMORY_LINE.match(line)
        if m:
            memory.append({"caption": m["caption"], "distance": float(m["dist"]),
                           "bearing": float(m["bearing"]), "ago": int(m["ago"]),
                           "relevance": float(m["rel"])})
    arrows = []
    for line in _section(lines, "The numbered arrows drawn on the image are the moves you can make:"):
        m = _ARROW_LINE.match(line)
        if m:
            arrows.append({"id": int(m[1]), "r": float(m[2]), "deg": float(m[3]),
                           "explored": bool(m[4])})
        elif line.startswith("0: turn around"):
            arrows.append({"id": 0, "r": 0.0, "deg": 180.0, "explored": False})
    if not arrows:  # the plain (VLMnav-style) prompt lists only the numbers
        m = re.search(r"moves you can make \(([\d, ]+);", prompt)
        if m:
            arrows = [{"id": int(x), "r": 0.0, "deg": 0.0, "explored": False}
                      for x in m[1].split(",") if x.strip()]
    return _Prompt(target, rooms, related, tuple(memory), tuple(arrows),
                   staged="Think in six stages" in prompt)


def _mentions(text: str, category: str) -> bool:
    return re.search(rf"\b{re.escape(_words(category))}s?\b", text.lower()) is not None


def _target_category(target: str, known: list[str]) -> str | None:
    """The category the task names: the longest known category in the task text."""
    hits = [c for c in known if _mentions(target, c)]
    return max(hits, key=lambda c: (len(c), c)) if hits else None


ALL_CATEGORIES = sorted(set(USUAL_ROOMS) | set(CONFUSABLE))
COLOUR_WORDS = frozenset({"black", "white", "grey", "brown", "beige", "red", "orange", "yellow",
                          "green", "cyan", "blue", "purple", "pink"})


# Colour words that shading turns into each other (a white chair in a dim room reads grey),
# so a description's colour accepts its look-alikes, as a person would.
COLOUR_ALIKE: dict[str, tuple[str, ...]] = {
    "white": ("grey",), "grey": ("white",), "beige": ("brown",), "brown": ("beige",),
}


@dataclass(frozen=True)
class _Want:
    """What the task asks for: a category and, for an instance goal, its colour word."""

    category: str | None
    colour: str | None = None

    def fits(self, obj: dict[str, Any]) -> bool:
        seen = obj.get("color")
        return (self.category is not None and obj["category"] == self.category
                and (self.colour is None or seen == self.colour
                     or seen in COLOUR_ALIKE.get(self.colour, ())))

    def phrase(self) -> str:
        what = _words(self.category or "")
        return f"{self.colour} {what}" if self.colour else what

    def in_caption(self, caption: str) -> bool:
        """A caption naming this instance ("a grey chair" fits "the white chair")."""
        what, text = _words(self.category or ""), caption.lower()
        return any(f"{c} {what}" in text
                   for c in (self.colour, *COLOUR_ALIKE.get(self.colour or "", ())))


def _want(request: VlmRequest, target: str, known: list[str]) -> _Want:
    """The category (and colour) to look for: from the text ("the red chair next to the bed":
    red chair; its relations stay in the prompt), or for an image goal from the goal image's
    perception (the last image: its largest object)."""
    if GOAL_IMAGE_TASK in target:
        goal = (request.perception or (None,))[-1] if len(request.images) >= 1 else None
        things = [o for o in (goal or {}).get("objects", []) if o["category"] != DOORWAY]
        if not things:
            return _Want(None)
        top = max(things, key=lambda o: (o["pixels"], -int(o["id"])))
        return _Want(top["category"], top.get("color"))
    cat = _target_category(target, known)
    first = target.strip().lower().split()
    colour = first[1] if len(first) > 2 and first[0] == "the" and first[1] in COLOUR_WORDS \
        else None
    return _Want(cat, colour if cat else None)


class StandinVlm:
    """Answers every role from the request: prompt, images and their perception."""

    source: Source = "standin"

    def __init__(self, config: VlmConfig | None = None) -> None:
        cfg = config or VlmConfig()
        self.knobs: StandinConfig = cfg.standin
        self.model = standin_model(cfg)
        self.name = f"standin:{standin_label(cfg)}"

    # -- the backend protocol ------------------------------------------------------------
    def generate(self, request: VlmRequest) -> VlmResponse:
        key = request.cache_key or hashlib.sha256(
            canonical(base_payload(request)).encode()).hexdigest()
        draws = _Draws(np.random.default_rng(int(key[:16], 16)))
        handler = {"decompose": self._decompose, "exec": self._exec, "stop": self._stop,
                   "caption": self._caption}[request.role]
        text = handler(request, draws)
        if request.role != "caption" and draws.hit(self.knobs.malformed_rate):
            text = self._malformed(text, request.role, draws)
        return VlmResponse(text=text, source="standin", model=self.model,
                           input_tokens=_tokens(request.prompt), output_tokens=_tokens(text),
                           injected=tuple(draws.injected))

    # -- perception through the error model ----------------------------------------------
    def _seen(self, request: VlmRequest, draws: _Draws) -> list[dict[str, Any]] | None:
        """The instances the model notices in the request's first image, after recall and
        confusion draws; ``None`` when the image has no perception (a robot frame)."""
        per = (request.perception or (None,))[0]
        if per is None:
            return None
        seen = []
        scale = self.knobs.recall_scale_px
        for obj in per.get("objects", []):
            u = float(draws.rng.random())
            if scale > 0 and u >= 1.0 - math.exp(-float(obj["pixels"]) / scale):
                draws.note("missed_detection", f"{obj['category']} ({obj['pixels']} px)")
                continue
            obj = dict(obj)
            alike = CONFUSABLE.get(obj["category"], ())
            if draws.hit(self.knobs.confusion_rate) and alike:
                other = alike[int(draws.rng.integers(len(alike)))]
                draws.note("confusion", f"{obj['category']} seen as {other}")
                obj["category"] = other
            seen.append(obj)
        return seen

    @staticmethod
    def _where(obj: dict[str, Any], width: float) -> str:
        u = float(obj["centroid_px"][0]) / max(width, 1.0)
        return "on the left" if u < 0.35 else ("on the right" if u > 0.65 else "ahead")

    @staticmethod
    def _room(seen: list[dict[str, Any]]) -> str | None:
        return likely_room(o["category"] for o in seen if o["category"] != DOORWAY)

    # -- roles ---------------------------------------------------------------------------
    def _decompose(self, request: VlmRequest, draws: _Draws) -> str:
        task = parse_prompt(request.prompt).target
        want = _want(request, task, ALL_CATEGORIES)
        cat = want.category or _target_category(task, ALL_CATEGORIES) or task.replace(" ", "_")
        described = f"a {want.phrase()}" if GOAL_IMAGE_TASK in task and want.category else task
        graph = {
            "target": _words(cat),
            "attributes": {
                "description": f"{described} in a home",
                "appearance": list(APPEARANCE.get(cat, ())),
                "usual_locations": [_words(r) for r in USUAL_ROOMS.get(cat, ())],
            },
            "related_objects": [_words(o) for o in RELATED.get(cat, ())],
            "rooms": [_words(r) for r in USUAL_ROOMS.get(cat, ())],
            "relations": [{"subject": _words(cat), "relation": "near", "object": _words(o)}
                          for o in RELATED.get(cat, ())]
                         + [{"subject": _words(cat), "relation": "in", "object": _words(r)}
                            for r in USUAL_ROOMS.get(cat, ())],
        }
        return ("A home usually keeps this object in the rooms listed; related objects "
                "help to find it.\n" + json.dumps(graph, sort_keys=True))

    def _caption(self, request: VlmRequest, draws: _Draws) -> str:
        seen = self._seen(request, draws)
        if seen is None:
            return "I cannot make out the scene in this image."
        things = [o for o in seen if o["category"] != DOORWAY]
        doors = [o for o in seen if o["category"] == DOORWAY]
        per = (request.perception or (None,))[0] or {}
        width = float(per.get("width", 1))
        if not things and not doors:
            return "An empty part of a room: floor and walls, no furniture in view."
        parts = [f"a {o['color']} {_words(o['category'])} {self._where(o, width)} "
                 f"({o['near_depth_m']:.1f} m)" for o in things[:5]]
        parts += [f"a doorway {self._where(o, width)}" for o in doors[:1]]
        room = self._room(seen)
        where = f" This looks like a {_words(room)}." if room else ""
        return "I see " + ", ".join(parts) + "." + where

    def _stop(self, request: VlmRequest, draws: _Draws) -> str:
        seen = self._seen(request, draws)
        task = parse_prompt(request.prompt).target
        if seen is None:
            return "I cannot see the scene well enough to confirm the target.\n{\"done\": 0}"
        want = _want(request, task, sorted({o["category"] for o in seen} | set(ALL_CATEGORIES)))
        t = next((o for o in seen if want.fits(o)), None)
        if t is not None and 0 < t["near_depth_m"] <= STOP_NEAR_M:
            return (f"The {_words(t['category'])} is right in front, about "
                    f"{t['near_depth_m']:.1f} m away.\n" + '{"done": 1}')
        why = (f"The {_words(t['category'])} is visible but about {t['near_depth_m']:.1f} m "
               "away." if t is not None else "The target is not in view.")
        if draws.hit(self.knobs.false_stop_rate):
            draws.note("false_stop", why)
            return "The target seems to be right here.\n{\"done\": 1}"
        return why + '\n{"done": 0}'

    def _exec(self, request: VlmRequest, draws: _Draws) -> str:
        p = parse_prompt(request.prompt)
        seen = self._seen(request, draws)
        per = (request.perception or (None,))[0] or {}
        labels = {int(a["id"]): a["label_px"] for a in per.get("arrows", [])}
        ids = [a["id"] for a in p.arrows]
        moves = [a for a in p.arrows if a["id"] != 0]
        cats = sorted({o["category"] for o in seen or []} | set(ALL_CATEGORIES))
        reason, choice, visible = self._decide(p, seen or [], labels, moves, ids,
                                               width=float(per.get("width", 1)),
                                               want=_want(request, p.target, cats))
        others = [i for i in ids if i != choice]
        if draws.hit(self.knobs.wrong_arrow_rate) and others:
            wrong = others[int(draws.rng.integers(len(others)))]
            draws.note("wrong_arrow", f"{choice} -> {wrong}")
            choice = wrong
        return reason + "\n" + json.dumps({"action": int(choice), "target_visible": visible})

    def _decide(self, p: _Prompt, seen: list[dict[str, Any]], labels: dict[int, Any],
                moves: list[dict[str, Any]], ids: list[int], *, width: float, want: _Want
                ) -> tuple[str, int, bool]:
        """The six stages as the prompt drives them: (reasoning, arrow, target visible)."""
        if not moves:
            return "No arrow leads anywhere; turning around.", 0 if 0 in ids else ids[0], False
        target = want.category
        lines = []
        # Stage 1 and 6: the target in view -> the arrow whose label is nearest to it.
        t = next((o for o in seen if want.fits(o)), None)
        if t is not None:
            best = self._toward_pixel(moves, labels, t["centroid_px"])
            if best is not None:
                return (f"1. I see a {t['color']} {_words(t['category'])} "
                        f"{self._where(t, width)}, about {t['near_depth_m']:.1f} m away.\n"
                        f"6. Arrow {best} leads toward it.", best, True)
        if not p.staged:  # the plain prompt: no memory, no graph, no stages
            best = self._explore(moves)
            return f"The target is not in view; arrow {best} leads somewhere new.", best, False
        room = self._room(seen)
        lines.append("1. " + (f"This looks like a {_words(room)}." if room
                              else "Nothing tells me what room this is."))
        # Stage 2: a memory that names the target, then one naming a related object.
        for wanted, what in ((target, "the target"), *((r, "a related object")
                                                         for r in p.related)):
            if not wanted:
                continue
            mem = next((m for m in p.memory if (_mentions(m["caption"], wanted)
                                                 if wanted != target or not want.colour
                                                 else want.in_caption(m["caption"]))
                        and m["distance"] >= MEMORY_REACHED_M), None)
            if mem is not None:
                best = self._toward_bearing(moves, ids, mem["bearing"])
                return ("\n".join(lines) + f"\n2. Memory: {what} ({_words(wanted)}) was seen "
                        f"{mem['distance']:.1f} m away at {mem['bearing']:.0f} deg, "
                        f"{mem['ago']} steps ago.\n5. Arrow {best} heads that way.", best, False)
        lines.append("2. Memory holds nothing about the target." if p.memory
                     else "2. No memory yet.")
        # Stage 3: related objects from the knowledge graph, in view.
        rel = next((o for o in seen if any(o["category"] == r.replace(" ", "_")
                                           or _words(o["category"]) == r for r in p.related)),
                   None)
        if rel is not None:
            best = self._toward_pixel(moves, labels, rel["centroid_px"])
            if best is not None:
                return ("\n".join(lines) + f"\n3. A {_words(rel['category'])} is in view; the "
                        f"target is often near one.\n5. Arrow {best} leads toward it.", best, False)
        # Stage 4: a room where the target is unlikely -> a doorway, else turn around.
        if p.rooms and room is not None and _words(room) not in p.rooms:
            door = next((o for o in seen if o["category"] == DOORWAY), None)
            if door is not None:
                best = self._toward_pixel(moves, labels, door["centroid_px"])
                if best is not None:
                    return ("\n".join(lines) + f"\n4. A {p.target} is unlikely in a "
                            f"{_words(room)}; a doorway is {self._where(door, width)}.\n"
                            f"5. Arrow {best} leads to it.", best, False)
            if 0 in ids:
                return ("\n".join(lines) + f"\n4. A {p.target} is unlikely in a "
                        f"{_words(room)}; turning around.", 0, False)
        # Stage 5: explore (unexplored, longer arrows).
        best = self._explore(moves)
        return ("\n".join(lines) + f"\n5. Arrow {best} leads where I have not been.", best, False)

    @staticmethod
    def _toward_pixel(moves: list[dict[str, Any]], labels: dict[int, Any],
                      px: list[float]) -> int | None:
        drawn = [a for a in moves if a["id"] in labels]
        if not drawn:
            return None
        best: int = min(drawn, key=lambda a: (abs(labels[a["id"]][0] - px[0])
                                              + 0.25 * abs(labels[a["id"]][1] - px[1]), a["id"]))["id"]
        return best

    @staticmethod
    def _toward_bearing(moves: list[dict[str, Any]], ids: list[int], bearing: float) -> int:
        if abs(bearing) > BEHIND_DEG and 0 in ids:
            return 0
        best: int = min(moves, key=lambda a: (abs(a["deg"] - bearing), a["id"]))["id"]
        return best

    @staticmethod
    def _explore(moves: list[dict[str, Any]]) -> int:
        r_max = max(a["r"] for a in moves) or 1.0
        best: int = max(moves, key=lambda a: ((0.0 if a["explored"] else 1.0) + 0.3 * a["r"] / r_max,
                                              -a["id"]))["id"]
        return best

    # -- the format error ----------------------------------------------------------------
    @staticmethod
    def _malformed(text: str, role: str, draws: _Draws) -> str:
        reasoning = text.rsplit("\n", 1)[0] if "\n" in text else text
        kind = int(draws.rng.integers(3))
        if role == "exec":
            broken = (reasoning + "\nI would take the arrow in the middle.",
                      reasoning + '\n{"action": ', reasoning + '\n{"action": 99}')[kind]
        elif role == "stop":
            broken = (reasoning + "\nMaybe.", reasoning + '\n{"done": ',
                      reasoning + '\n{"done": "perhaps"}')[kind]
        else:
            broken = (reasoning, text[: max(1, len(text) // 2)], reasoning + "\n[1, 2, 3]")[kind]
        draws.note("malformed", ("no JSON", "truncated JSON", "invalid value")[kind])
        return broken
