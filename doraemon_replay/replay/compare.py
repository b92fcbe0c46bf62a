"""Finding the first difference between a logged and a replayed decision."""

from __future__ import annotations

import difflib
import math
from dataclasses import dataclass
from typing import Any

# The order fields are reported in when several differ: the most explanatory first.
FIELD_ORDER = ("graph", "query", "stop_vote", "stop_votes", "candidates", "memory_added",
               "retrieval", "stuck", "escape", "precision", "vlm", "fallback", "chosen", "action",
               "flags", "stop_reason")


# Inside a field: the ranking before its summary, the score before its parts.
NESTED_ORDER = ("ranked", "id", "score", "sem", "spa", "key", "time", "flag", "active")


@dataclass(frozen=True)
class Difference:
    path: str
    logged: Any
    replayed: Any


def first_difference(logged: Any, replayed: Any, *, tolerance: float = 0.0,
                     path: str = "") -> Difference | None:
    """The first place two JSON-like values differ (floats exactly, unless ``tolerance``)."""
    if isinstance(logged, dict) and isinstance(replayed, dict):
        order = FIELD_ORDER if not path else NESTED_ORDER
        keys = [k for k in order if k in logged or k in replayed]
        keys += sorted((set(logged) | set(replayed)) - set(keys))
        for k in keys:
            if k not in logged or k not in replayed:
                return Difference(f"{path}.{k}".lstrip("."), logged.get(k, "<absent>"),
                                  replayed.get(k, "<absent>"))
            d = first_difference(logged[k], replayed[k], tolerance=tolerance,
                                 path=f"{path}.{k}".lstrip("."))
            if d:
                return d
        return None
    if isinstance(logged, list) and isinstance(replayed, list):
        for i, (a, b) in enumerate(zip(logged, replayed, strict=False)):
            d = first_difference(a, b, tolerance=tolerance, path=f"{path}[{i}]")
            if d:
                return d
        if len(logged) != len(replayed):
            return Difference(f"{path} (length)", len(logged), len(replayed))
        return None
    if isinstance(logged, float | int) and isinstance(replayed, float | int) \
            and not isinstance(logged, bool) and not isinstance(replayed, bool):
        if logged == replayed:
            return None
        if tolerance > 0 and math.isclose(float(logged), float(replayed), rel_tol=0.0,
                                          abs_tol=tolerance):
            return None
        return Difference(path, logged, replayed)
    return None if logged == replayed else Difference(path, logged, replayed)


def prompt_difference(logged: str, replayed: str) -> str:
    """Where two prompts differ: the section heading, the line, and both versions."""
    a, b = logged.splitlines(), replayed.splitlines()
    i = next((k for k, (la, lb) in enumerate(zip(a, b, strict=False)) if la != lb), None)
    if i is None:
        i = min(len(a), len(b))
        if len(a) == len(b):
            return "prompts are identical (images, model, generation config or call order differ)"
    section = next((a[j].rstrip(":") for j in range(min(i, len(a)) - 1, -1, -1)
                    if a[j].endswith(":")), "the start")
    la = a[i] if i < len(a) else "<no line>"
    lb = b[i] if i < len(b) else "<no line>"
    diff = [d for d in difflib.unified_diff(a, b, "logged", "replayed", lineterm="", n=0)][2:8]
    return (f"prompt differs in '{section}', line {i + 1}: logged {la!r}, replayed {lb!r}\n    "
            + "\n    ".join(diff))
