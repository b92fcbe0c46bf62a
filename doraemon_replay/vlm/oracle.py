"""The oracle stand-in VLM: deterministic answers from the simulator's ground truth.

It answers every role from the request's ``context`` (the frame's visible
objects from segmentation, the candidate arrows) in the same text formats a
real VLM would use, a short reasoning and then the JSON, so the whole
pipeline, the parser included, runs unchanged. It is **not** a VLM: every
log and table made with it says ``vlm = oracle``, and its success rate says
nothing about any model's.
"""

from __future__ import annotations

import json
import math
from typing import Any

from doraemon_replay.vlm.commonsense import (
    APPEARANCE,
    RELATED,
    USUAL_ROOMS,
    likely_room,
    target_likely_in,
)
from doraemon_replay.vlm.types import VlmRequest, VlmResponse

ORACLE_MODEL = "oracle-gt-v1"
STOP_NEAR_DEPTH_M = 1.2
STOP_MIN_PIXELS = 50
DOOR_REACH_M = 1.0


def _tokens(text: str) -> int:
    return max(1, len(text.split()))


class OracleVlm:
    """Answers from ground truth; needs ``request.context``."""

    name = "oracle"
    source = "oracle"

    def generate(self, request: VlmRequest) -> VlmResponse:
        ctx = request.context or {}
        handler = {"decompose": self._decompose, "exec": self._exec, "stop": self._stop,
                   "caption": self._caption}[request.role]
        text = handler(ctx)
        return VlmResponse(text=text, source="oracle", model=ORACLE_MODEL,
                           input_tokens=_tokens(request.prompt), output_tokens=_tokens(text))

    # -- roles ---------------------------------------------------------------------------
    @staticmethod
    def _visible(ctx: dict[str, Any]) -> list[dict[str, Any]] | None:
        objs = ctx.get("objects")
        return None if objs is None else sorted(objs, key=lambda o: (-o["pixels"], o["id"]))

    def _decompose(self, ctx: dict[str, Any]) -> str:
        target = str(ctx.get("target", "object"))
        graph = {
            "target": target.replace("_", " "),
            "attributes": {
                "description": f"a {target.replace('_', ' ')} in a home",
                "appearance": list(APPEARANCE.get(target, ())),
                "usual_locations": list(USUAL_ROOMS.get(target, ())),
            },
            "related_objects": list(RELATED.get(target, ())),
            "rooms": list(USUAL_ROOMS.get(target, ())),
            "relations": [{"subject": target, "relation": "near", "object": o}
                          for o in RELATED.get(target, ())]
                         + [{"subject": target, "relation": "in", "object": r}
                            for r in USUAL_ROOMS.get(target, ())],
        }
        return ("A home usually keeps this object in the rooms listed; related objects "
                "help to find it.\n" + json.dumps(graph, sort_keys=True))

    def _caption(self, ctx: dict[str, Any]) -> str:
        objs = self._visible(ctx)
        if objs is None:
            return ("The oracle stand-in cannot caption this frame: it has no ground-truth "
                    "segmentation (a robot frame).")
        if not objs:
            return "An empty part of a room: floor and walls, no furniture in view."
        names = [f"{o['category'].replace('_', ' ')} ({o['near_depth_m']:.1f} m)" for o in objs[:6]]
        room = likely_room(o["category"] for o in objs)
        where = f" This looks like a {room.replace('_', ' ')}." if room else ""
        return "I see " + ", ".join(names) + "." + where

    def _target(self, ctx: dict[str, Any]) -> dict[str, Any] | None:
        target = ctx.get("target")
        for o in self._visible(ctx) or []:
            if o["category"] == target:
                return o
        return None

    def _stop(self, ctx: dict[str, Any]) -> str:
        if ctx.get("objects") is None:
            return 'No ground truth for this frame, so the target cannot be confirmed.\n{"done": 0}'
        t = self._target(ctx)
        if t and t["pixels"] >= STOP_MIN_PIXELS and t["near_depth_m"] <= STOP_NEAR_DEPTH_M:
            return (f"The {t['category'].replace('_', ' ')} is right in front, "
                    f"{t['near_depth_m']:.2f} m away.\n" + '{"done": 1}')
        if t:
            return (f"The {t['category'].replace('_', ' ')} is visible but still "
                    f"{t['near_depth_m']:.2f} m away.\n" + '{"done": 0}')
        return 'The target is not in view.\n{"done": 0}'

    def _exec(self, ctx: dict[str, Any]) -> str:
        cands = [c for c in ctx.get("candidates", []) if int(c["id"]) != 0]
        if not cands:
            return "No arrow leads anywhere; turning around.\n" + '{"action": 0}'
        t = self._target(ctx)
        if t is not None:
            best = min(cands, key=lambda c: (_dist(c.get("endpoint_xy"), t["xy"])
                                             if c.get("endpoint_xy") else
                                             _dist(c.get("endpoint_px"), t["centroid_px"]),
                                             int(c["id"])))
            return (f"Stage 6: the {t['category'].replace('_', ' ')} is visible; arrow "
                    f"{best['id']} leads toward it.\n"
                    + json.dumps({"action": int(best["id"]), "target_visible": True}))
        objs = self._visible(ctx) or []
        room = likely_room(o["category"] for o in objs)
        leave = room is not None and not target_likely_in(str(ctx.get("target")), room)
        doors = ctx.get("doors") or []
        r_max = max(float(c["r"]) for c in cands) or 1.0

        def score(c: dict[str, Any]) -> tuple[float, int]:
            s = (0.0 if c.get("explored") else 1.0) + 0.3 * float(c["r"]) / r_max
            if c.get("endpoint_xy") and any(_dist(c["endpoint_xy"], d) <= DOOR_REACH_M
                                            for d in doors):
                s += 0.8 if leave else 0.3
            return (round(s, 9), -int(c["id"]))

        best = max(cands, key=score)
        why = (f"this looks like a {room.replace('_', ' ')}, where a {ctx.get('target')} is "
               "unlikely, so head for a doorway" if leave else "explore where I have not been")
        return (f"Stage 5: the target is not in view; {why}.\n"
                + json.dumps({"action": int(best["id"]), "target_visible": False}))


def _dist(a: Any, b: Any) -> float:
    if a is None or b is None:
        return math.inf
    return math.hypot(float(a[0]) - float(b[0]), float(a[1]) - float(b[1]))
