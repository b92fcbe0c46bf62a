"""Checking every JSON record of a log as it is read: types, finiteness, ranges.

The reader calls :func:`check_record` on each record of our JSON topics and
:func:`check_metadata` on the ``doraemon.episode`` metadata, so nothing past
the reader (replay, eval, view, sweep, resim, cache) ever sees a NaN pose, a
step record that is a list, a step number of 2**70 or an embedding that does
not decode. A bad record is a :class:`BadRecord` (an input error, exit 3)
naming the log, the topic, the step and the field; ``doraemon doctor`` runs the
same checks and lists every bad record.

The rules are the documented record schemas of ``docs/log-format.md``
(``doraemon_replay/log/schema.py``) plus what the readers rely on: every
number is finite and within physical bounds, every list has the shape its
consumers index.
"""

from __future__ import annotations

import base64
import binascii
import math
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from doraemon_replay.log.errors import LogError
from doraemon_replay.log.schema import EMBEDDING, EPISODE, MEMORY, STEP, TIMING, VLM

MAX_INT = 2**63 - 1  # MCAP times and our seeds are 64-bit
MAX_STEP = 10**9
MAX_COORD = 1e6  # metres; anything further is not a house or a robot's run
MAX_NUMBER = 1e15  # scores, tokens, latencies: finite and below this
MAX_EMBEDDING_DIM = 1 << 16


class BadRecord(LogError):
    """A record whose CRC is valid but whose content is malformed (exit 3)."""


class _Bad(Exception):
    """A rule broken at ``where`` (a dotted field path)."""

    def __init__(self, where: str, what: str) -> None:
        super().__init__(f"{where}: {what}" if where else what)


Rule = Callable[[Any, str], None]


def _describe(value: Any) -> str:
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "a boolean"
    if isinstance(value, int):
        return f"{value}" if abs(value) < 10**12 else "a huge integer"
    if isinstance(value, float):
        return repr(value) if not math.isfinite(value) or abs(value) < 1e12 else "a huge number"
    if isinstance(value, str):
        return "a string"
    if isinstance(value, list):
        return "a list"
    if isinstance(value, dict):
        return "an object"
    return type(value).__name__


# -- rules --------------------------------------------------------------------------------
def integer(lo: int = -MAX_INT, hi: int = MAX_INT) -> Rule:
    def rule(v: Any, where: str) -> None:
        if isinstance(v, bool) or not isinstance(v, int):
            raise _Bad(where, f"expected an integer, got {_describe(v)}")
        if not lo <= v <= hi:
            raise _Bad(where, f"{_describe(v)} is outside [{lo}, {hi}]")
    return rule


def number(lo: float = -MAX_NUMBER, hi: float = MAX_NUMBER) -> Rule:
    def rule(v: Any, where: str) -> None:
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise _Bad(where, f"expected a number, got {_describe(v)}")
        if isinstance(v, float) and not math.isfinite(v):
            raise _Bad(where, f"{v!r} is not a finite number")
        if not lo <= v <= hi:
            raise _Bad(where, f"{_describe(v)} is outside [{lo:g}, {hi:g}]")
    return rule


def boolean(v: Any, where: str) -> None:
    if not isinstance(v, bool):
        raise _Bad(where, f"expected true or false, got {_describe(v)}")


def string(v: Any, where: str) -> None:
    if not isinstance(v, str):
        raise _Bad(where, f"expected a string, got {_describe(v)}")


def one_of(*values: str) -> Rule:
    def rule(v: Any, where: str) -> None:
        if not isinstance(v, str) or v not in values:
            raise _Bad(where, f"expected one of {', '.join(values)}, got {_describe(v)}")
    return rule


def nullable(inner: Rule) -> Rule:
    def rule(v: Any, where: str) -> None:
        if v is not None:
            inner(v, where)
    return rule


def anything(v: Any, where: str) -> None:
    _finite_everywhere(v, where)


def array(item: Rule, *, length: int | None = None, max_length: int = 10**7) -> Rule:
    def rule(v: Any, where: str) -> None:
        if not isinstance(v, list):
            raise _Bad(where, f"expected a list, got {_describe(v)}")
        if length is not None and len(v) != length:
            raise _Bad(where, f"expected {length} values, got {len(v)}")
        if len(v) > max_length:
            raise _Bad(where, f"{len(v)} values, more than {max_length}")
        for i, x in enumerate(v):
            item(x, f"{where}[{i}]")
    return rule


def obj(required: Mapping[str, Rule] | None = None,
        optional: Mapping[str, Rule] | None = None) -> Rule:
    """An object with these keys (more keys are allowed; every number anywhere is finite)."""
    req, opt = dict(required or {}), dict(optional or {})

    def rule(v: Any, where: str) -> None:
        if not isinstance(v, dict):
            raise _Bad(where, f"expected an object, got {_describe(v)}")
        for key, r in req.items():
            if key not in v:
                raise _Bad(_join(where, key), "missing")
            r(v[key], _join(where, key))
        for key, r in opt.items():
            if key in v:
                r(v[key], _join(where, key))
        for key, value in v.items():
            if key not in req and key not in opt:
                _finite_everywhere(value, _join(where, key))
    return rule


def _join(where: str, key: str) -> str:
    return f"{where}.{key}" if where else key


def _finite_everywhere(v: Any, where: str) -> None:
    if isinstance(v, float):
        if not math.isfinite(v):
            raise _Bad(where, f"{v!r} is not a finite number")
        if abs(v) > MAX_NUMBER:
            raise _Bad(where, "a huge number")
    elif isinstance(v, int) and not isinstance(v, bool):
        if abs(v) > MAX_INT:
            raise _Bad(where, "an integer beyond 64 bits")
    elif isinstance(v, dict):
        for key, value in v.items():
            _finite_everywhere(value, _join(where, str(key)))
    elif isinstance(v, list):
        for i, x in enumerate(v):
            _finite_everywhere(x, f"{where}[{i}]")


def _embedding_data(v: Any, where: str) -> None:
    string(v, where)
    try:
        base64.b64decode(v, validate=True)
    except (binascii.Error, ValueError):
        raise _Bad(where, "not valid base64") from None


# -- the records ----------------------------------------------------------------------------
COORD = number(-MAX_COORD, MAX_COORD)
ANGLE = number(-1e3, 1e3)  # radians; unwrapped yaw grows slowly, never to thousands
UNIT = number(-MAX_NUMBER, MAX_NUMBER)
POSE = obj({"x": COORD, "y": COORD, "z": COORD, "yaw": ANGLE})
POINT = array(COORD, length=2)
STEP_NO = integer(0, MAX_STEP)
TIME_NS = integer(0, MAX_INT)
ACTION = obj({"type": one_of("move", "turn_around", "stop", "escape")},
             {"r": number(-1e3, 1e3), "theta": ANGLE})
CANDIDATE = obj({"id": integer(0, 10**6), "kind": string},
                {"r": number(-1e3, 1e3), "theta": ANGLE, "r_free": number(-1e3, 1e6),
                 "endpoint_xy": nullable(POINT),
                 "endpoint_px": nullable(array(number(-1e7, 1e7), length=2)),
                 "explored": nullable(boolean)})
RANKED = obj({"id": string, "score": UNIT},
             {"sem": UNIT, "spa": UNIT, "key": UNIT, "time": UNIT, "level": integer(0, 3)})
RETRIEVAL = obj(optional={"best": nullable(UNIT), "ranked": nullable(array(RANKED)),
                          "expanded": nullable(array(array(RANKED))),
                          "failed": nullable(boolean)})
STUCK = obj(optional={k: nullable(UNIT) for k in ("eta", "rho", "score", "area_gain")}
            | {"flag": nullable(boolean), "rho_infinite": nullable(boolean),
               "escape": nullable(string)})
ESCAPE = obj({"kind": string}, {"action": nullable(anything)})
FALLBACK = obj({"reason": string}, {"chosen": nullable(integer())})
PRECISION = obj({"active": boolean}, {"trigger": nullable(string), "step": nullable(STEP_NO),
                                      "off_step": nullable(STEP_NO),
                                      "off_reason": nullable(string)})
NODE = obj({"id": integer(0, 10**9), "x": COORD, "y": COORD},
           {"neighbors": array(integer(0, 10**9)), "step": nullable(STEP_NO), "yaw": ANGLE,
            "caption": nullable(string), "embedded_text": nullable(string),
            "keywords": nullable(array(string)), "target_likelihood": nullable(UNIT)})
TREE_NODE = obj({"id": string}, {"hull": nullable(array(POINT)), "x": COORD, "y": COORD,
                                 "level": integer(0, 3), "children": nullable(array(string)),
                                 "label": nullable(string)})
TREE = obj({"nodes": array(TREE_NODE)}, {"root": nullable(string)})
DECISION = obj(optional={
    "step": STEP_NO, "t_ns": TIME_NS, "action": nullable(ACTION),
    "candidates": nullable(array(CANDIDATE)), "chosen": nullable(integer(-1, 10**6)),
    "escape": nullable(ESCAPE), "fallback": nullable(FALLBACK), "flags": nullable(array(string)),
    "graph": nullable(obj()), "memory_added": nullable(NODE), "pose": nullable(POSE),
    "precision": nullable(PRECISION), "query": nullable(obj()), "retrieval": nullable(RETRIEVAL),
    "stop_reason": nullable(string), "stop_vote": nullable(integer(0, 1)),
    "stop_votes": nullable(array(integer(0, 1))), "stuck": nullable(STUCK),
    "vlm": nullable(array(string)), "rebuild": nullable(obj()),
    "precision_event": nullable(one_of("on", "off"))})

def _memory(v: Any, where: str) -> None:
    """A ``node`` record holds its node, a ``rebuild`` record its tree."""
    obj({"kind": one_of("node", "rebuild"), "step": STEP_NO})(v, where)
    if v["kind"] == "node":
        obj({"node": NODE})(v, where)
    else:
        obj({"tree": TREE})(v, where)


RECORDS: dict[str, Rule] = {
    STEP: obj({"step": STEP_NO, "t_ns": TIME_NS, "pose": POSE}, {
        "pose_after": nullable(POSE), "moved": nullable(number(0, MAX_COORD)),
        "collided": nullable(boolean), "action": nullable(ACTION),
        "candidates": nullable(array(CANDIDATE)), "chosen": nullable(integer(-1, 10**6)),
        "stop_votes": nullable(array(integer(0, 1))), "precision_mode": nullable(boolean),
        "stuck": nullable(STUCK), "retrieval": nullable(RETRIEVAL),
        "camera_pose": nullable(array(COORD, length=16)),
        "visible_objects": nullable(array(integer(0, 2**31))), "decision": nullable(DECISION)}),
    VLM: obj({"role": one_of("decompose", "exec", "stop", "caption"), "model": string,
              "key": string, "prompt": string, "answer": string,
              "source": one_of("live", "cache", "standin", "oracle"),
              "tokens": obj({"input": integer(0, 10**12), "output": integer(0, 10**12)})},
             {"step": nullable(STEP_NO),
              "latency_ms": nullable(number(0, MAX_NUMBER)), "ordinal": integer(0, MAX_STEP),
              "images": nullable(array(string)),
              "injected": array(obj({"kind": string}, {"detail": string}))}),
    MEMORY: lambda v, where: _memory(v, where),
    EMBEDDING: obj({"node": integer(-1, 10**9), "dim": integer(1, MAX_EMBEDDING_DIM),
                    "dtype": one_of("float32"), "data_b64": _embedding_data},
                   {"text": string}),
    EPISODE: obj({"steps": integer(0, MAX_STEP), "stop_reason": string,
                  "path_length": number(0, MAX_COORD * 100)},
                 {"success": nullable(boolean), "spl": nullable(number(0, 1)),
                  "geodesic_distance": nullable(number(0, MAX_COORD * 100)),
                  "target": nullable(string), "final_pose": nullable(POSE),
                  "found_object": nullable(integer(0, 2**31)), "interrupted": nullable(boolean),
                  "house_seed": nullable(integer(0, MAX_INT)),
                  "episode": nullable(integer(0, MAX_INT))}),
    TIMING: obj(),
}

_SEEDS = obj(optional={"house_seed": nullable(integer(0, MAX_INT)),
                       "episode_index": integer(0, MAX_INT),
                       "episode_seed": integer(0, MAX_INT)})
METADATA: dict[str, Rule] = {
    "config": obj(), "house": nullable(obj()), "episode": nullable(obj(optional={
        "goal_ids": array(integer(0, 2**31)), "geodesic_distance": nullable(number(0, 1e8)),
        "start": nullable(POSE)})),
    "task": nullable(obj(optional={"category": nullable(string),
                                   "instruction": nullable(string)})),
    "seeds": nullable(_SEEDS), "vlm": nullable(obj(optional={"backend": nullable(string),
                                                              "model": nullable(string)})),
    "camera": nullable(obj(optional={"width": integer(1, 1 << 15), "height": integer(1, 1 << 15)}
                           | {k: number(-1e7, 1e7) for k in ("fx", "fy", "cx", "cy")})),
    "ablation": nullable(obj(optional={k: boolean for k in (
        "dorsal_stream", "ventral_stream", "code_vlm", "nav_ensurance")})),
    "robot": nullable(obj()), "provenance": nullable(obj()),
}


def problem(topic: str, data: Any) -> str | None:
    """What is wrong with ``data`` as a record of ``topic`` (None when it is fine)."""
    rule = RECORDS.get(topic)
    if rule is None:
        return None
    try:
        rule(data, "")
    except _Bad as exc:
        return str(exc)
    if topic == EMBEDDING:
        size = len(base64.b64decode(data["data_b64"]))
        if size != 4 * data["dim"]:
            return f"data_b64: {size} bytes do not hold dim={data['dim']} float32 values"
    return None


def where(topic: str, data: Any, log_time: int) -> str:
    """``topic at step N`` when the record names a sane step, else its time."""
    step = data.get("step") if isinstance(data, dict) else None
    if isinstance(step, int) and not isinstance(step, bool) and 0 <= step <= MAX_STEP:
        return f"{topic} at step {step}"
    return f"{topic} at t={log_time} ns"


def check_record(path: Path, topic: str, data: Any, log_time: int) -> None:
    """Raise :class:`BadRecord` if ``data`` is not a valid record of ``topic``."""
    what = problem(topic, data)
    if what is not None:
        raise BadRecord(f"{path}: bad record on {where(topic, data, log_time)}: {what}; the log "
                        "is damaged or was edited: 'doraemon doctor' lists every bad record")


def metadata_problems(metadata: Mapping[str, Any]) -> list[str]:
    """What is wrong with the decoded ``doraemon.episode`` metadata (empty when fine)."""
    out = []
    for key, rule in METADATA.items():
        if key not in metadata:
            continue
        try:
            rule(metadata[key], key)
        except _Bad as exc:
            out.append(f"metadata {exc}")
    if isinstance(metadata.get("config"), dict):
        from doraemon_replay.config import Config
        from doraemon_replay.errors import DoraemonError

        try:
            Config.from_dict(metadata["config"])
        except DoraemonError as exc:
            out.append(f"metadata config: {exc}")
        except (TypeError, ValueError, KeyError, AttributeError) as exc:
            out.append(f"metadata config: {type(exc).__name__}: {exc}")
    return out


def check_metadata(path: Path, metadata: Mapping[str, Any]) -> None:
    """Raise :class:`BadRecord` naming the first problem of the log's metadata."""
    problems = metadata_problems(metadata)
    if problems:
        raise BadRecord(f"{path}: bad {problems[0]}; the log is damaged or was edited: "
                        "'doraemon doctor' lists every bad record")
