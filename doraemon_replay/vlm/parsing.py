"""Reading VLM answers without crashing and without guessing.

The order is fixed: strict JSON, then the last JSON object inside the text,
then an explicit ``action: k`` / ``done: 1`` pattern. Never "the first integer
anywhere". An answer that names no valid choice becomes a fallback with its
reason; the caller records it.
"""

from __future__ import annotations

import json
import re
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

MAX_SCAN = 50_000  # characters of an answer that are searched for JSON
_DECODER = json.JSONDecoder()


@dataclass(frozen=True, slots=True)
class Parsed:
    """A parsed choice: ``value`` is None when the answer gave none (``method == "fallback"``)."""

    value: int | None
    method: str  # "json" | "last_json" | "pattern" | "fallback"
    reason: str | None = None


def json_objects(text: str) -> list[dict[str, Any]]:
    """Top-level JSON objects embedded in the text, in order."""
    found: list[dict[str, Any]] = []
    text = text[:MAX_SCAN]
    i = text.find("{")
    while i != -1:
        try:
            obj, end = _DECODER.raw_decode(text, i)
        except (ValueError, RecursionError):
            i = text.find("{", i + 1)
            continue
        if isinstance(obj, dict):
            found.append(obj)
        i = text.find("{", end)
    return found


def _strict_object(text: str) -> Any:
    """``json.loads(text)``, None where it fails; a text whose first character past the
    whitespace is not ``{`` is no JSON object, so it is not parsed (JSON's whitespace is
    a part of what :meth:`str.lstrip` strips)."""
    if not text.lstrip().startswith("{"):
        return None
    try:
        return json.loads(text)
    except (ValueError, RecursionError):
        return None


def _as_int(value: Any) -> int | None:
    if isinstance(value, bool):
        return None
    if isinstance(value, int):
        return value
    if isinstance(value, float) and value.is_integer() and abs(value) < 2**31:
        return int(value)
    if isinstance(value, str) and re.fullmatch(r"\s*-?\d{1,9}\s*", value):
        return int(value)
    return None


def _choose(text: str, field: str, valid: Sequence[int], pattern: re.Pattern[str]) -> Parsed:
    if not isinstance(text, str) or not text.strip():
        return Parsed(None, "fallback", "empty answer")
    candidates: list[tuple[str, Any]] = []
    strict = _strict_object(text)
    if isinstance(strict, dict) and field in strict:
        candidates.append(("json", strict[field]))
    else:
        objs = [o for o in json_objects(text) if field in o]
        if objs:
            candidates.append(("last_json", objs[-1][field]))
        else:
            matches = pattern.findall(text[:MAX_SCAN])
            if matches:
                candidates.append(("pattern", matches[-1]))
    if not candidates:
        return Parsed(None, "fallback", f"no {field!r} in the answer")
    method, raw = candidates[0]
    value = _as_int(raw)
    if value is None:
        return Parsed(None, "fallback", f"{field!r} is not an integer: {str(raw)[:40]!r}")
    if value not in valid:
        shown = ", ".join(map(str, sorted(valid)[:12]))
        return Parsed(None, "fallback", f"{field} {value} is not a valid choice ({shown})")
    return Parsed(value, method, None)


_ACTION = re.compile(r"""["']?\baction["']?\s*[:=]\s*["']?(-?\d{1,9})\b""", re.IGNORECASE)
_DONE = re.compile(r"""["']?\bdone["']?\s*[:=]\s*["']?([01])\b""", re.IGNORECASE)


def parse_action(text: str, valid: Sequence[int]) -> Parsed:
    """The candidate number an exec answer chose, if it is one of ``valid``."""
    return _choose(text, "action", valid, _ACTION)


def parse_done(text: str) -> Parsed:
    """The stop vote of a stop answer: 1 or 0."""
    return _choose(text, "done", (0, 1), _DONE)


def parse_json_object(text: object) -> tuple[dict[str, Any] | None, str]:
    """The answer's JSON object (strict, else the last embedded one) and how it was found;
    anything but a string (a stored answer that is not text) has none."""
    if not isinstance(text, str):
        return None, "fallback"
    strict = _strict_object(text)
    if isinstance(strict, dict):
        return strict, "json"
    objs = json_objects(text)
    return (objs[-1], "last_json") if objs else (None, "fallback")
