"""Plain typed records shared by the simulator, the agent, the logs and the evaluators.

Conventions (one place, used everywhere): z-up world frame, metres, yaw in
radians counter-clockwise from +x, time in integer nanoseconds of sim time
from the episode start. Pixel coordinates have their origin at the centre of
the top-left pixel (OpenCV's convention).
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field, fields
from typing import Any, Literal, Protocol

import numpy as np

ActionType = Literal["move", "turn_around", "stop", "escape"]
ACTION_TYPES: tuple[str, ...] = ("move", "turn_around", "stop", "escape")

# The six ObjectNav categories of HM3D; every generated house holds some of them.
OBJECTNAV_CATEGORIES: tuple[str, ...] = ("chair", "bed", "sofa", "toilet", "tv_monitor", "plant")


def wrap_angle(angle: float) -> float:
    """Wrap an angle to [-pi, pi)."""
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


@dataclass(frozen=True, slots=True)
class Pose:
    """A planar robot pose in the world frame; ``z`` is the base height (0 on the floor)."""

    x: float
    y: float
    z: float = 0.0
    yaw: float = 0.0

    def xy(self) -> np.ndarray:
        """The position as a float64 array ``[x, y]``."""
        return np.array([self.x, self.y], dtype=np.float64)

    def to_dict(self) -> dict[str, float]:
        return {"x": self.x, "y": self.y, "z": self.z, "yaw": self.yaw}

    @classmethod
    def from_dict(cls, data: dict[str, float]) -> Pose:
        return cls(
            x=float(data["x"]), y=float(data["y"]), z=float(data.get("z", 0.0)),
            yaw=float(data.get("yaw", 0.0)),
        )


@dataclass(frozen=True, slots=True)
class Action:
    """A polar action: rotate by ``theta`` (counter-clockwise), then move forward ``r``.

    A turn-around is ``r = 0, theta = pi``; a stop is ``r = 0, theta = 0``.
    """

    type: ActionType
    r: float = 0.0
    theta: float = 0.0

    def __post_init__(self) -> None:
        if self.type not in ACTION_TYPES:
            raise ValueError(f"unknown action type {self.type!r}; expected one of {ACTION_TYPES}")
        if not (math.isfinite(self.r) and math.isfinite(self.theta)) or self.r < 0.0:
            raise ValueError(f"action needs a finite r >= 0 and a finite theta, got {self}")

    @classmethod
    def move(cls, r: float, theta: float) -> Action:
        return cls("move", float(r), float(theta))

    @classmethod
    def stop(cls) -> Action:
        return cls("stop", 0.0, 0.0)

    @classmethod
    def turn_around(cls) -> Action:
        return cls("turn_around", 0.0, math.pi)

    @property
    def is_stop(self) -> bool:
        return self.type == "stop"

    def to_dict(self) -> dict[str, object]:
        return {"type": self.type, "r": self.r, "theta": self.theta}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Action:
        # __post_init__ refuses a type outside ActionType, so a str is checked where it counts.
        return cls(str(data["type"]), float(data["r"]), float(data["theta"]))  # type: ignore[arg-type]


@dataclass(frozen=True, slots=True)
class CameraIntrinsics:
    """Pinhole intrinsics in pixels; ``cx, cy`` use the pixel-centre origin convention."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    @classmethod
    def from_hfov(cls, width: int, height: int, hfov_deg: float) -> CameraIntrinsics:
        """Square-pixel intrinsics for a horizontal field of view."""
        f = (width / 2.0) / math.tan(math.radians(hfov_deg) / 2.0)
        return cls(width, height, f, f, (width - 1) / 2.0, (height - 1) / 2.0)

    @property
    def vfov_deg(self) -> float:
        return math.degrees(2.0 * math.atan((self.height / 2.0) / self.fy))

    def matrix(self) -> np.ndarray:
        return np.array(
            [[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]], dtype=np.float64
        )

    def to_dict(self) -> dict[str, float | int]:
        return {"width": self.width, "height": self.height, "fx": self.fx, "fy": self.fy,
                "cx": self.cx, "cy": self.cy}


@dataclass(frozen=True, slots=True)
class Task:
    """What the agent is asked to find: an ObjectNav category, optionally an instruction."""

    category: str
    instruction: str | None = None

    @property
    def text(self) -> str:
        """The words the agent reasons about: the instruction if given, else the category."""
        return self.instruction if self.instruction else self.category.replace("_", " ")

    def to_dict(self) -> dict[str, str | None]:
        return {"category": self.category, "instruction": self.instruction}


@dataclass(slots=True)
class Observation:
    """One RGB-D frame with the pose it was taken from.

    ``rgb`` is ``(H, W, 3) uint8``; ``depth`` is ``(H, W) float32`` z-depth in
    metres (0 where unknown); ``segmentation`` is ``(H, W) int32`` object ids of
    the house spec (0 = no object; simulator only, ``None`` on a robot).
    ``t_world_camera`` is the 4x4 pose of the camera (OpenCV axes: x right,
    y down, z forward) in the world frame.
    """

    rgb: np.ndarray
    depth: np.ndarray
    pose: Pose
    intrinsics: CameraIntrinsics
    t_world_camera: np.ndarray
    step: int
    t_ns: int
    segmentation: np.ndarray | None = None
    extras: dict[str, object] = field(default_factory=dict)


@dataclass(frozen=True, slots=True)
class StepOutcome:
    """What the world reports about one executed action (the ``info`` of ``step``)."""

    moved: float
    collided: bool
    pose_before: Pose
    pose_after: Pose
    duration_s: float


class _NotPlain(Exception):
    """A value :func:`_json_copy` leaves to the JSON round trip."""


def _json_copy(value: Any) -> Any:
    """``json.loads(json.dumps(value, allow_nan=False))`` for plain data (dicts with string
    keys, lists, tuples, strings, ints, bools, None and finite floats, each of exactly its
    built-in type), without writing the text: the same values, tuples as lists, every
    container new. Anything else raises :class:`_NotPlain`."""
    t = type(value)
    if t is str or t is int or t is bool or value is None:
        return value
    if t is float:
        if math.isfinite(value):
            return value
        raise _NotPlain
    if t is dict:
        out = {}
        for k, v in value.items():
            if type(k) is not str:
                raise _NotPlain  # JSON would turn the key into a string
            out[k] = _json_copy(v)
        return out
    if t is list or t is tuple:
        return [_json_copy(v) for v in value]
    raise _NotPlain


class AnsweredRequest(Protocol):
    """What a decision keeps of each VLM request it made: the VLM layer's record of it
    (:class:`~doraemon_replay.vlm.record.VlmRecord`), as it was answered."""

    @property
    def key(self) -> str: ...

    def to_json(self) -> dict[str, Any]: ...


@dataclass
class Decision:
    """The step contract's output: it explains and replays one step.

    Plain data that serialises to JSON losslessly: floats are written with
    Python's shortest round-trip repr, infinities never appear (an infinite rho
    is null with ``rho_infinite``), embeddings are float32 values written as
    floats (exact). The log's step record holds :meth:`as_logged`.
    """

    step: int
    t_ns: int
    pose: dict[str, float]
    action: Action | None  # None in a perception-only pass (no action was decided)
    chosen: int | None
    candidates: list[dict[str, Any]]
    vlm: list[AnsweredRequest] = field(default_factory=list)  # the step's VLM records
    memory_added: dict[str, Any] | None = None
    rebuild: dict[str, Any] | None = None
    retrieval: dict[str, Any] | None = None
    stuck: dict[str, Any] | None = None
    escape: dict[str, Any] | None = None
    precision: dict[str, Any] = field(default_factory=lambda: {"active": False, "trigger": None})
    precision_event: str | None = None  # "on" or "off" at the step precision mode switched
    stop_vote: int | None = None
    stop_votes: list[int] = field(default_factory=list)
    fallback: dict[str, Any] | None = None
    graph: dict[str, Any] | None = None
    query: dict[str, Any] | None = None  # step 0: the retrieval query's text and embedding
    flags: list[str] = field(default_factory=list)
    stop_reason: str | None = None

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["action"] = self.action.to_dict() if self.action is not None else None
        d["vlm"] = [v.to_json() for v in self.vlm]
        return d

    def as_logged(self) -> dict[str, Any]:
        """The decision as a step record holds it: VLM records by key (they are on
        /doraemon/vlm), embeddings on /doraemon/embedding, the hierarchy on /doraemon/memory.
        Replay compares exactly this form."""
        # A shallow copy is enough: the JSON round trip below copies everything, and the
        # hierarchy (dropped) and the embeddings (stripped) are never deep-copied.
        d = {f.name: getattr(self, f.name) for f in fields(self) if f.name != "rebuild"}
        d["action"] = self.action.to_dict() if self.action is not None else None
        if d.get("memory_added"):
            d["memory_added"] = {k: v for k, v in d["memory_added"].items() if k != "embedding"}
        if d.get("query"):
            d["query"] = {"text": d["query"]["text"]}
        d["vlm"] = [v.key for v in self.vlm]
        # As through JSON and back: tuples become lists, exactly as a reader sees the record.
        # A JSON copy of a dict is a dict; both copies type their result Any.
        try:
            return _json_copy(d)  # type: ignore[no-any-return]
        except (_NotPlain, RecursionError):  # let JSON convert (or refuse) it
            return json.loads(json.dumps(d, allow_nan=False))  # type: ignore[no-any-return]

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), sort_keys=True, allow_nan=False)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Decision:
        """``d`` as :meth:`to_dict` gives it, but for ``vlm``: the records themselves
        (``VlmRecord.from_json`` of each entry; this module is below the VLM layer)."""
        data = dict(d)
        data["action"] = Action.from_dict(d["action"]) if d.get("action") else None
        return cls(**data)
