"""The field rules of our JSON records: each one checks a value and states its JSON Schema.

A record's dataclass (:mod:`doraemon_replay.log.records`) names one rule per
field; the reader's validation and the JSON Schema that a new log carries are
both derived from those rules, so the two can never disagree. The rules are
the documented schemas plus what the readers rely on: every number is finite
and within physical bounds, every list has the shape its consumers index.
"""

from __future__ import annotations

import base64
import binascii
import math
from abc import ABC, abstractmethod
from collections.abc import Mapping
from typing import Any

MAX_INT = 2**63 - 1  # MCAP times and our seeds are 64-bit
MAX_STEP = 10**9
MAX_COORD = 1e6  # metres; anything further is not a house or a robot's run
MAX_NUMBER = 1e15  # scores, tokens, latencies: finite and below this
MAX_EMBEDDING_DIM = 1 << 16


class Bad(Exception):
    """A rule broken at ``where`` (a dotted field path)."""

    def __init__(self, where: str, what: str) -> None:
        super().__init__(f"{where}: {what}" if where else what)


def describe(value: Any) -> str:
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


def join(where: str, key: str) -> str:
    return f"{where}.{key}" if where else key


def finite_everywhere(v: Any, where: str) -> None:
    """Every number anywhere in ``v`` is finite and within 64 bits."""
    if isinstance(v, float):
        if not math.isfinite(v):
            raise Bad(where, f"{v!r} is not a finite number")
        if abs(v) > MAX_NUMBER:
            raise Bad(where, "a huge number")
    elif isinstance(v, int) and not isinstance(v, bool):
        if abs(v) > MAX_INT:
            raise Bad(where, "an integer beyond 64 bits")
    elif isinstance(v, dict):
        for key, value in v.items():
            finite_everywhere(value, join(where, str(key)))
    elif isinstance(v, list):
        for i, x in enumerate(v):
            finite_everywhere(x, f"{where}[{i}]")


def finite_ok(v: Any) -> bool:
    """:func:`finite_everywhere` as a predicate: no paths built, no exception raised."""
    t = type(v)
    if t is float:
        f: float = v
        return -MAX_NUMBER <= f <= MAX_NUMBER  # NaN compares false
    if t is str or t is bool or v is None:
        return True
    if t is int:
        i: int = v
        return -MAX_INT <= i <= MAX_INT
    if t is dict:
        return all(map(finite_ok, v.values()))
    if t is list:
        return all(map(finite_ok, v))
    try:  # anything else (a subclass): the raising walk decides
        finite_everywhere(v, "")
    except Bad:
        return False
    return True


class Rule(ABC):
    """Checks one value (:meth:`check`) and describes it as JSON Schema (:meth:`schema`)."""

    @abstractmethod
    def check(self, v: Any, where: str) -> None:
        """Raise :class:`Bad` naming ``where`` when ``v`` breaks the rule."""

    def ok(self, v: Any) -> bool:
        """Whether ``v`` passes :meth:`check`, answered without building error paths: the
        readers' fast path. It may answer False for a value :meth:`check` accepts (the
        caller then runs :meth:`check`), never True for one it rejects."""
        try:
            self.check(v, "")
        except Bad:
            return False
        return True

    @abstractmethod
    def schema(self) -> dict[str, Any]:
        """The rule as a JSON Schema fragment."""

    def __call__(self, v: Any, where: str) -> None:
        self.check(v, where)


class Integer(Rule):
    def __init__(self, lo: int = -MAX_INT, hi: int = MAX_INT) -> None:
        self.lo, self.hi = lo, hi

    def check(self, v: Any, where: str) -> None:
        if isinstance(v, bool) or not isinstance(v, int):
            raise Bad(where, f"expected an integer, got {describe(v)}")
        if not self.lo <= v <= self.hi:
            raise Bad(where, f"{describe(v)} is outside [{self.lo}, {self.hi}]")

    def ok(self, v: Any) -> bool:
        if type(v) is int:
            return self.lo <= v <= self.hi
        return super().ok(v)

    def schema(self) -> dict[str, Any]:
        return {"type": "integer", "minimum": self.lo, "maximum": self.hi}


class Number(Rule):
    def __init__(self, lo: float = -MAX_NUMBER, hi: float = MAX_NUMBER) -> None:
        self.lo, self.hi = lo, hi
        self.finite_bounds = math.isfinite(lo) and math.isfinite(hi)

    def check(self, v: Any, where: str) -> None:
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise Bad(where, f"expected a number, got {describe(v)}")
        if isinstance(v, float) and not math.isfinite(v):
            raise Bad(where, f"{v!r} is not a finite number")
        if not self.lo <= v <= self.hi:
            raise Bad(where, f"{describe(v)} is outside [{self.lo:g}, {self.hi:g}]")

    def ok(self, v: Any) -> bool:
        t = type(v)
        if (t is float or t is int) and self.finite_bounds:
            f: float = v
            return self.lo <= f <= self.hi  # NaN compares false; finite bounds exclude inf
        return super().ok(v)

    def schema(self) -> dict[str, Any]:
        return {"type": "number", "minimum": self.lo, "maximum": self.hi}


class Boolean(Rule):
    def check(self, v: Any, where: str) -> None:
        if not isinstance(v, bool):
            raise Bad(where, f"expected true or false, got {describe(v)}")

    def ok(self, v: Any) -> bool:
        return v is True or v is False

    def schema(self) -> dict[str, Any]:
        return {"type": "boolean"}


class String(Rule):
    def check(self, v: Any, where: str) -> None:
        if not isinstance(v, str):
            raise Bad(where, f"expected a string, got {describe(v)}")

    def ok(self, v: Any) -> bool:
        return isinstance(v, str)

    def schema(self) -> dict[str, Any]:
        return {"type": "string"}


class Base64(String):
    """A string of standard base64."""

    def check(self, v: Any, where: str) -> None:
        super().check(v, where)
        try:
            base64.b64decode(v, validate=True)
        except (binascii.Error, ValueError):
            raise Bad(where, "not valid base64") from None

    def ok(self, v: Any) -> bool:
        return Rule.ok(self, v)

    def schema(self) -> dict[str, Any]:
        return {"type": "string", "contentEncoding": "base64"}


class OneOf(Rule):
    def __init__(self, *values: str) -> None:
        self.values = values

    def check(self, v: Any, where: str) -> None:
        if not isinstance(v, str) or v not in self.values:
            raise Bad(where, f"expected one of {', '.join(self.values)}, got {describe(v)}")

    def ok(self, v: Any) -> bool:
        return isinstance(v, str) and v in self.values

    def schema(self) -> dict[str, Any]:
        return {"enum": list(self.values)}


class Nullable(Rule):
    def __init__(self, inner: Rule) -> None:
        self.inner = inner

    def check(self, v: Any, where: str) -> None:
        if v is not None:
            self.inner.check(v, where)

    def ok(self, v: Any) -> bool:
        return v is None or self.inner.ok(v)

    def schema(self) -> dict[str, Any]:
        return {"anyOf": [self.inner.schema(), {"type": "null"}]}


class Anything(Rule):
    """Any JSON value whose numbers are all finite."""

    def check(self, v: Any, where: str) -> None:
        finite_everywhere(v, where)

    def ok(self, v: Any) -> bool:
        return finite_ok(v)

    def schema(self) -> dict[str, Any]:
        return {}


class Array(Rule):
    def __init__(self, item: Rule, *, length: int | None = None,
                 max_length: int = 10**7) -> None:
        self.item, self.length, self.max_length = item, length, max_length

    def check(self, v: Any, where: str) -> None:
        if not isinstance(v, list):
            raise Bad(where, f"expected a list, got {describe(v)}")
        if self.length is not None and len(v) != self.length:
            raise Bad(where, f"expected {self.length} values, got {len(v)}")
        if len(v) > self.max_length:
            raise Bad(where, f"{len(v)} values, more than {self.max_length}")
        for i, x in enumerate(v):
            self.item.check(x, f"{where}[{i}]")

    def ok(self, v: Any) -> bool:
        if not isinstance(v, list):
            return False
        if (self.length is not None and len(v) != self.length) or len(v) > self.max_length:
            return False
        return all(map(self.item.ok, v))

    def schema(self) -> dict[str, Any]:
        out: dict[str, Any] = {"type": "array", "items": self.item.schema(),
                               "maxItems": self.max_length}
        if self.length is not None:
            out["minItems"] = out["maxItems"] = self.length
        return out


class Obj(Rule):
    """An object with these keys (more keys are allowed; every number anywhere is finite)."""

    def __init__(self, required: Mapping[str, Rule] | None = None,
                 optional: Mapping[str, Rule] | None = None, *, title: str | None = None,
                 description: str | None = None,
                 descriptions: Mapping[str, str] | None = None) -> None:
        self.required, self.optional = dict(required or {}), dict(optional or {})
        self.title, self.description = title, description
        self.descriptions = dict(descriptions or {})
        self._fast: Any = None  # the fast path, compiled on first use (:func:`_compile_obj`)

    def check(self, v: Any, where: str) -> None:
        if not isinstance(v, dict):
            raise Bad(where, f"expected an object, got {describe(v)}")
        for key, r in self.required.items():
            if key not in v:
                raise Bad(join(where, key), "missing")
            r.check(v[key], join(where, key))
        for key, r in self.optional.items():
            if key in v:
                r.check(v[key], join(where, key))
        for key, value in v.items():
            if key not in self.required and key not in self.optional:
                finite_everywhere(value, join(where, key))

    def ok(self, v: Any) -> bool:
        result: bool = _fast_of(self)(v)
        return result

    def schema(self) -> dict[str, Any]:
        props = {}
        for key, r in sorted((self.required | self.optional).items()):
            props[key] = r.schema()
            if key in self.descriptions:
                props[key] = {**props[key], "description": self.descriptions[key]}
        out: dict[str, Any] = {"type": "object", "properties": props}
        if self.required:
            out["required"] = sorted(self.required)
        if self.title:
            out["title"] = self.title
        if self.description:
            out["description"] = self.description
        return out


class Tagged(Rule):
    """An object whose ``tag`` field picks the further rules it obeys (the memory record)."""

    def __init__(self, base: Obj, tag: str, cases: Mapping[str, Obj]) -> None:
        self.base, self.tag, self.cases = base, tag, dict(cases)

    def check(self, v: Any, where: str) -> None:
        self.base.check(v, where)
        self.cases[v[self.tag]].check(v, where)

    def ok(self, v: Any) -> bool:
        if not self.base.ok(v):
            return False
        tag = v.get(self.tag)
        case = self.cases.get(tag) if isinstance(tag, str) else None
        return case is not None and case.ok(v)

    def schema(self) -> dict[str, Any]:
        out = self.base.schema()
        out["allOf"] = [{"if": {"properties": {self.tag: {"const": value}}},
                         "then": case.schema()} for value, case in sorted(self.cases.items())]
        return out


# -- the fast path, compiled --------------------------------------------------------------------
# An object's fast path is one generated function: its required keys tested inline (a
# number's type and bounds, a string's type, ...), every other key through one fused
# predicate of its rule, where the plain path made a call per rule layer per value: reading
# a log checks thousands of values a step. Each inline test is at least as strict
# as the rule's check (JSON gives exact types: a value of another type answers False and
# the caller runs the raising check, which decides), so it never accepts what check rejects.


def _inline(rule: Rule, x: str, names: dict[str, Any]) -> str:
    """A Python expression, true only when the value named ``x`` passes ``rule``."""
    if type(rule) is Nullable:
        return f"({x} is None or {_inline(rule.inner, x, names)})"
    if type(rule) is Number and rule.finite_bounds:
        return (f"((type({x}) is float or type({x}) is int) and "
                f"{rule.lo!r} <= {x} <= {rule.hi!r})")  # the bounds exactly as given
    if type(rule) is Integer:
        return f"(type({x}) is int and {int(rule.lo)} <= {x} <= {int(rule.hi)})"
    if type(rule) is Boolean:
        return f"({x} is True or {x} is False)"
    if type(rule) is String:
        return f"(type({x}) is str)"
    if type(rule) is OneOf:
        name = f"_s{len(names)}"
        names[name] = frozenset(rule.values)
        return f"(type({x}) is str and {x} in {name})"
    if type(rule) is Anything:
        return f"_finite({x})"
    if type(rule) is Array:
        item = f"_f{len(names)}"
        names[item] = _predicate(rule.item)
        size = f"len({x}) <= {rule.max_length}"
        if rule.length is not None:
            size += f" and len({x}) == {rule.length}"
        return f"(type({x}) is list and {size} and all(map({item}, {x})))"
    name = f"_f{len(names)}"
    # An object: its own compiled path itself, not through its ``ok`` (a call less per
    # object); a tagged one, base64, ...: their ``ok``.
    names[name] = _fast_of(rule) if type(rule) is Obj else rule.ok
    return f"{name}({x})"


_INLINED = (Nullable, Number, Integer, Boolean, String, OneOf, Anything, Array)


def _predicate(rule: Rule) -> Any:
    """``rule``'s fast predicate: its inline test as a function, else its ``ok``."""
    if type(rule) is Obj:
        return _fast_of(rule)
    if type(rule) not in _INLINED:
        return rule.ok
    names: dict[str, Any] = {"_finite": finite_ok}
    return eval(f"lambda y: {_inline(rule, 'y', names)}", names)


def _fast_of(rule: Obj) -> Any:
    """``rule``'s compiled fast path, compiled on first use."""
    if rule._fast is None:
        rule._fast = _compile_obj(rule)
    return rule._fast


def _compile_obj(rule: Obj) -> Any:
    """The generated fast path of ``rule`` (see above): each key the rule names tested
    inline (a required one must be there), the count of those present telling whether
    any other key is there; each other key's numbers must be finite."""
    names: dict[str, Any] = {"_finite": finite_ok, "_missing": _MISSING,
                             "_known": frozenset(rule.required) | frozenset(rule.optional)}
    lines = ["def ok(v):", "    if type(v) is not dict:", "        return False"]
    for i, (key, r) in enumerate(rule.required.items()):
        x = f"x{i}"
        lines += [f"    {x} = v.get({key!r}, _missing)",
                  f"    if {x} is _missing or not {_inline(r, x, names)}:",
                  "        return False"]
    lines.append(f"    n = {len(rule.required)}")
    optional = [(k, r) for k, r in rule.optional.items() if k not in rule.required]
    for i, (key, r) in enumerate(optional, len(rule.required)):
        x = f"x{i}"
        lines += [f"    {x} = v.get({key!r}, _missing)", f"    if {x} is not _missing:",
                  f"        if not {_inline(r, x, names)}:", "            return False",
                  "        n += 1"]
    # Keys no field names: their numbers finite (the count says whether there are any).
    lines += ["    if len(v) == n:", "        return True", "    for k, x in v.items():",
              "        if k not in _known and not _finite(x):", "            return False",
              "    return True"]
    exec("\n".join(lines), names)  # our own source, generated from our own rules
    return names["ok"]


_MISSING = object()


# -- shared shapes ------------------------------------------------------------------------------
COORD = Number(-MAX_COORD, MAX_COORD)
ANGLE = Number(-1e3, 1e3)  # radians; unwrapped yaw grows slowly, never to thousands
UNIT = Number(-MAX_NUMBER, MAX_NUMBER)
POSE = Obj({"x": COORD, "y": COORD, "z": COORD, "yaw": ANGLE})
POINT = Array(COORD, length=2)
STEP_NO = Integer(0, MAX_STEP)
TIME_NS = Integer(0, MAX_INT)
BOOLEAN = Boolean()
STRING = String()
ANY = Anything()
ACTION = Obj({"type": OneOf("move", "turn_around", "stop", "escape")},
             {"r": Number(-1e3, 1e3), "theta": ANGLE})
CANDIDATE = Obj({"id": Integer(0, 10**6), "kind": STRING},
                {"r": Number(-1e3, 1e3), "theta": ANGLE, "r_free": Number(-1e3, 1e6),
                 "endpoint_xy": Nullable(POINT),
                 "endpoint_px": Nullable(Array(Number(-1e7, 1e7), length=2)),
                 "explored": Nullable(BOOLEAN)})
RANKED = Obj({"id": STRING, "score": UNIT},
             {"sem": UNIT, "spa": UNIT, "key": UNIT, "time": UNIT, "level": Integer(0, 3)})
RETRIEVAL = Obj(optional={"best": Nullable(UNIT), "ranked": Nullable(Array(RANKED)),
                          "expanded": Nullable(Array(Array(RANKED))),
                          "failed": Nullable(BOOLEAN)})
STUCK = Obj(optional={k: Nullable(UNIT) for k in ("eta", "rho", "score", "area_gain")}
            | {"flag": Nullable(BOOLEAN), "rho_infinite": Nullable(BOOLEAN),
               "escape": Nullable(STRING)})
ESCAPE = Obj({"kind": STRING}, {"action": Nullable(ANY)})
FALLBACK = Obj({"reason": STRING}, {"chosen": Nullable(Integer())})
PRECISION = Obj({"active": BOOLEAN}, {"trigger": Nullable(STRING), "step": Nullable(STEP_NO),
                                      "off_step": Nullable(STEP_NO),
                                      "off_reason": Nullable(STRING)})
NODE = Obj({"id": Integer(0, 10**9), "x": COORD, "y": COORD},
           {"neighbors": Array(Integer(0, 10**9)), "step": Nullable(STEP_NO), "yaw": ANGLE,
            "caption": Nullable(STRING), "embedded_text": Nullable(STRING),
            "keywords": Nullable(Array(STRING)), "target_likelihood": Nullable(UNIT)})
TREE_NODE = Obj({"id": STRING}, {"hull": Nullable(Array(POINT)), "x": COORD, "y": COORD,
                                 "level": Integer(0, 3), "children": Nullable(Array(STRING)),
                                 "label": Nullable(STRING)})
TREE = Obj({"nodes": Array(TREE_NODE)}, {"root": Nullable(STRING)})
DECISION = Obj(optional={
    "step": STEP_NO, "t_ns": TIME_NS, "action": Nullable(ACTION),
    "candidates": Nullable(Array(CANDIDATE)), "chosen": Nullable(Integer(-1, 10**6)),
    "escape": Nullable(ESCAPE), "fallback": Nullable(FALLBACK), "flags": Nullable(Array(STRING)),
    "graph": Nullable(Obj()), "memory_added": Nullable(NODE), "pose": Nullable(POSE),
    "precision": Nullable(PRECISION), "query": Nullable(Obj()), "retrieval": Nullable(RETRIEVAL),
    "stop_reason": Nullable(STRING), "stop_vote": Nullable(Integer(0, 1)),
    "stop_votes": Nullable(Array(Integer(0, 1))), "stuck": Nullable(STUCK),
    "vlm": Nullable(Array(STRING)), "rebuild": Nullable(Obj()),
    "precision_event": Nullable(OneOf("on", "off"))})
