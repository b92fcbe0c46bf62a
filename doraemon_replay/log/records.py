"""The records of an episode log, one dataclass each: what they hold, their JSON, their schema.

Every JSON record a log holds (``docs/log-format.md``) and its
``doraemon.episode`` metadata is a dataclass here. Each field names its
:mod:`~doraemon_replay.log.rules` rule, and both the reader's validation and the
JSON Schema a new log carries in its MCAP Schema records are generated from
those fields, so the dataclass, the check and the schema can never disagree.

``to_json`` gives the record as written (our writer sorts the keys);
``from_json`` reads it back, tolerating older shapes: a field a 1.0 or 1.1 log
lacks takes its default, and keys this version does not know are kept in
``extra`` and written back unchanged. Fields marked ``omit_none`` are left out
when None (``subgoal`` of an ObjectNav step, the GOAT fields of an episode).

The decision is written here too (:func:`write_decision`), so every producer
(the sim recorder, the live API, the agent pass) writes it the same way.
"""

# ruff: noqa: RUF009 - spec() and _extra() return dataclasses.field(...) with the rule attached

from __future__ import annotations

import base64
import dataclasses
import json
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, ClassVar, Protocol, Self

import numpy as np

from doraemon_replay.log import rules as r
from doraemon_replay.log.schema import (
    EMBEDDING,
    EPISODE,
    MEMORY,
    STEP,
    SUBGOAL,
    TIMING,
    VLM,
)
from doraemon_replay.types import CameraIntrinsics, Decision, Pose, Task

if TYPE_CHECKING:
    from doraemon_replay.config import Config
    from doraemon_replay.world.episodes import Episode
    from doraemon_replay.world.goals import Goal
    from doraemon_replay.world.goat import GoatEpisode
    from doraemon_replay.world.spec import HouseSpec

JSON = dict[str, Any]


def spec(rule: r.Rule, default: Any = dataclasses.MISSING, *, doc: str | None = None,
         omit_none: bool = False, factory: Any = dataclasses.MISSING) -> Any:
    """A record field: its rule, its default (none: required), its schema description."""
    meta = {"rule": rule, "doc": doc, "omit_none": omit_none}
    if factory is not dataclasses.MISSING:
        return field(default_factory=factory, metadata=meta)
    return field(default=default, metadata=meta)


def _extra() -> Any:
    return field(default_factory=dict, metadata={"extra": True}, compare=True)


# Per class, computed once: a recorder converts a few records every step.
_FIELDS: dict[type[Any], tuple[dataclasses.Field[Any], ...]] = {}
_NAMES: dict[type[Any], tuple[frozenset[str], tuple[str, ...]]] = {}


def _record_fields(cls: type[Any]) -> tuple[dataclasses.Field[Any], ...]:
    fs = _FIELDS.get(cls)
    if fs is None:
        fs = _FIELDS[cls] = tuple(f for f in dataclasses.fields(cls) if not f.metadata.get("extra"))
    return fs


def _field_names(cls: type[Any]) -> tuple[frozenset[str], tuple[str, ...]]:
    """The record's field names and, in order, those that are required."""
    names = _NAMES.get(cls)
    if names is None:
        fs = _record_fields(cls)
        names = _NAMES[cls] = (frozenset(f.name for f in fs),
                               tuple(f.name for f in fs if _required(f)))
    return names


def _required(f: dataclasses.Field[Any]) -> bool:
    return f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING


@dataclass
class Record:
    """Base of the JSON records: generated rule and schema, ``to_json`` / ``from_json``."""

    TOPIC: ClassVar[str] = ""
    TITLE: ClassVar[str] = ""
    DESCRIPTION: ClassVar[str] = ""

    @classmethod
    def rule(cls) -> r.Rule:
        """The rule every record of this type obeys (generated from the fields)."""
        return _rule_of(cls)

    @classmethod
    def json_schema(cls) -> JSON:
        """The JSON Schema of this record, as a new log carries it."""
        out = cls.rule().schema()
        out.update({"title": cls.TITLE, "description": cls.DESCRIPTION})
        return out

    @classmethod
    def problem(cls, data: Any) -> str | None:
        """What is wrong with ``data`` as this record (None when it is fine)."""
        rule = cls.rule()
        try:
            if rule.ok(data):  # the fast path; the raising check words what is wrong
                return None
        except RecursionError:
            pass
        try:
            rule.check(data, "")
        except r.Bad as exc:
            return str(exc)
        return None

    def to_json(self) -> JSON:
        out: JSON = {}
        for f in _record_fields(type(self)):
            value = getattr(self, f.name)
            if value is None and f.metadata.get("omit_none"):
                continue
            out[f.name] = value
        out.update(getattr(self, "extra", {}))
        return out

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> Self:
        known, required = _field_names(cls)
        missing = [name for name in required if name not in data]
        if missing:
            raise ValueError(f"a {cls.TITLE} record lacks {', '.join(missing)}")
        kwargs: JSON = {k: v for k, v in data.items() if k in known}
        extra = {k: v for k, v in data.items() if k not in known}
        if extra:
            kwargs["extra"] = extra
        return cls(**kwargs)


_RULES: dict[type[Record], r.Rule] = {}


def _rule_of(cls: type[Record]) -> r.Rule:
    if cls not in _RULES:
        _RULES[cls] = _build_rule(cls)
    return _RULES[cls]


def _build_rule(cls: type[Record]) -> r.Rule:
    required: dict[str, r.Rule] = {}
    optional: dict[str, r.Rule] = {}
    docs: dict[str, str] = {}
    for f in _record_fields(cls):
        (required if _required(f) else optional)[f.name] = f.metadata["rule"]
        if f.metadata.get("doc"):
            docs[f.name] = f.metadata["doc"]
    return r.Obj(required, optional, descriptions=docs)


# -- the per-step records ---------------------------------------------------------------------
NULLABLE_POSE = r.Nullable(r.POSE)


@dataclass
class StepRecord(Record):
    """``/doraemon/step``: one agent step."""

    TOPIC: ClassVar[str] = STEP
    TITLE: ClassVar[str] = "doraemon.Step"
    DESCRIPTION: ClassVar[str] = (
        "One agent step: the pose the observation was taken from, the decision, and what the "
        "world did with it. Metres, radians (counter-clockwise), sim-time nanoseconds.")

    step: int = spec(r.STEP_NO)
    t_ns: int = spec(r.TIME_NS)
    pose: dict[str, float] = spec(r.POSE)
    pose_after: dict[str, float] | None = spec(NULLABLE_POSE, None)
    moved: float | None = spec(r.Nullable(r.Number(0, r.MAX_COORD)), None)
    collided: bool | None = spec(r.Nullable(r.BOOLEAN), None)
    action: JSON | None = spec(r.Nullable(r.ACTION), None)
    candidates: list[JSON] | None = spec(r.Nullable(r.Array(r.CANDIDATE)), None)
    chosen: int | None = spec(r.Nullable(r.Integer(-1, 10**6)), None)
    stop_votes: list[int] | None = spec(r.Nullable(r.Array(r.Integer(0, 1))), None)
    precision_mode: bool | None = spec(r.Nullable(r.BOOLEAN), None)
    stuck: JSON | None = spec(r.Nullable(r.STUCK), None)
    retrieval: JSON | None = spec(r.Nullable(r.RETRIEVAL), None)
    camera_pose: list[float] | None = spec(
        r.Nullable(r.Array(r.COORD, length=16)), None,
        doc="4x4 world-from-camera, row-major, OpenCV axes (x right, y down, z forward)")
    visible_objects: list[int] | None = spec(r.Nullable(r.Array(r.Integer(0, 2**31))), None)
    decision: JSON | None = spec(r.Nullable(r.DECISION), None,
                                 doc="the agent's full Decision (replay compares it)")
    subgoal: int | None = spec(r.Integer(-1, r.MAX_STEP), None, omit_none=True,
                               doc="GOAT: the subgoal this step belongs to")
    stamp_ns: int | None = spec(r.Integer(-r.MAX_INT, r.MAX_INT), None, omit_none=True,
                                doc="ROS 2 import: the bag's own stamp of this step")
    extra: JSON = _extra()


def step_record(*, step: int, t_ns: int, pose: Pose, decision: Decision | None = None,
                pose_after: Pose | None = None, moved: float | None = None,
                collided: bool | None = None, t_world_camera: np.ndarray | None = None,
                visible_objects: list[int] | None = None, subgoal: int | None = None,
                stamp_ns: int | None = None) -> StepRecord:
    """The step record every producer writes: the step's pose and outcome, and the decision's
    summary fields beside the decision itself (as replay compares it)."""
    d = decision.as_logged() if decision is not None else None
    stuck = None
    if d is not None and d.get("stuck"):
        stuck = dict(d["stuck"])
        stuck["escape"] = d["escape"]["kind"] if d.get("escape") else None
    return StepRecord(
        step=step, t_ns=t_ns, pose=pose.to_dict(),
        pose_after=pose_after.to_dict() if pose_after is not None else None,
        moved=moved, collided=collided, action=d["action"] if d else None,
        candidates=d["candidates"] if d else None, chosen=d["chosen"] if d else None,
        stop_votes=d["stop_votes"] if d else None,
        precision_mode=bool(d["precision"]["active"]) if d else None, stuck=stuck,
        retrieval=d["retrieval"] if d else None,
        camera_pose=[float(v) for v in t_world_camera.reshape(-1)]
        if t_world_camera is not None else None,
        visible_objects=visible_objects, decision=d, subgoal=subgoal, stamp_ns=stamp_ns)


@dataclass
class VlmRecord(Record):
    """``/doraemon/vlm``: one VLM request as it was answered (the replay cache)."""

    TOPIC: ClassVar[str] = VLM
    TITLE: ClassVar[str] = "doraemon.VlmRecord"
    DESCRIPTION: ClassVar[str] = ("One VLM request as it was answered; this stream is the "
                                  "replay cache.")

    role: str = spec(r.OneOf("decompose", "exec", "stop", "caption"))
    model: str = spec(r.STRING)
    key: str = spec(r.STRING)
    prompt: str = spec(r.STRING)
    answer: str = spec(r.STRING)
    source: str = spec(r.OneOf("live", "cache", "standin", "oracle"))
    tokens: dict[str, int] = spec(r.Obj({"input": r.Integer(0, 10**12),
                                         "output": r.Integer(0, 10**12)}))
    step: int | None = spec(r.Nullable(r.STEP_NO), None)
    ordinal: int = spec(r.Integer(0, r.MAX_STEP), 0)
    images: list[str] | None = spec(r.Nullable(r.Array(r.STRING)), None,
                                    doc="SHA-256 of each image's decoded pixels")
    generation: JSON | None = spec(r.Nullable(r.Obj()), None)
    latency_ms: float | None = spec(r.Nullable(r.Number(0, r.MAX_NUMBER)), None)
    origin: str | None = spec(r.Nullable(r.STRING), None, doc="who first answered it")
    injected: list[dict[str, str]] = spec(
        r.Array(r.Obj({"kind": r.STRING}, {"detail": r.STRING})), factory=list,
        doc="errors the stand-in's error model injected into this answer (kind, detail)")
    extra: JSON = _extra()


_MEMORY_BASE = r.Obj({"kind": r.OneOf("node", "rebuild"), "step": r.STEP_NO},
                     {"node": r.NODE, "tree": r.TREE})


@dataclass
class MemoryRecord(Record):
    """``/doraemon/memory``: a node added (``kind`` node) or a hierarchy rebuild (rebuild)."""

    TOPIC: ClassVar[str] = MEMORY
    TITLE: ClassVar[str] = "doraemon.Memory"
    DESCRIPTION: ClassVar[str] = ("A memory node added (kind=node) or a hierarchy rebuild "
                                  "(kind=rebuild)")

    kind: str = spec(r.OneOf("node", "rebuild"))
    step: int = spec(r.STEP_NO)
    node: JSON | None = spec(r.NODE, None, omit_none=True)
    tree: JSON | None = spec(r.TREE, None, omit_none=True)
    extra: JSON = _extra()

    @classmethod
    def rule(cls) -> r.Rule:
        return _MEMORY_RULE


_MEMORY_RULE = r.Tagged(_MEMORY_BASE, "kind", {"node": r.Obj({"node": r.NODE}),
                                               "rebuild": r.Obj({"tree": r.TREE})})


@dataclass
class EmbeddingRecord(Record):
    """``/doraemon/embedding``: a node's embedding (node -1: the retrieval query), exact."""

    TOPIC: ClassVar[str] = EMBEDDING
    TITLE: ClassVar[str] = "doraemon.Embedding"
    DESCRIPTION: ClassVar[str] = "A node's embedding, exact: little-endian float32, base64"

    node: int = spec(r.Integer(-1, 10**9))
    dim: int = spec(r.Integer(1, r.MAX_EMBEDDING_DIM))
    dtype: str = spec(r.OneOf("float32"))
    data_b64: str = spec(r.Base64())
    text: str | None = spec(r.STRING, None, omit_none=True, doc="exactly what was embedded")
    extra: JSON = _extra()

    @classmethod
    def of(cls, node: int, vector: np.ndarray, text: str) -> EmbeddingRecord:
        """``node`` -1 is the retrieval query; ``text`` is exactly what was embedded."""
        v = np.ascontiguousarray(vector, dtype="<f4")
        return cls(node=int(node), dim=int(v.size), dtype="float32",
                   data_b64=base64.b64encode(v.tobytes()).decode("ascii"), text=text)

    def vector(self) -> np.ndarray:
        return np.frombuffer(base64.b64decode(self.data_b64), dtype="<f4").astype(np.float32)

    @classmethod
    def problem(cls, data: Any) -> str | None:
        what = super().problem(data)
        if what is None:
            size = len(base64.b64decode(data["data_b64"]))
            if size != 4 * data["dim"]:
                return f"data_b64: {size} bytes do not hold dim={data['dim']} float32 values"
        return what


@dataclass
class EpisodeRecord(Record):
    """``/doraemon/episode``: once, at the end of the episode."""

    TOPIC: ClassVar[str] = EPISODE
    TITLE: ClassVar[str] = "doraemon.Episode"
    DESCRIPTION: ClassVar[str] = "Once, at the end of the episode."

    steps: int = spec(r.Integer(0, r.MAX_STEP))
    stop_reason: str = spec(r.STRING)
    path_length: float = spec(r.Number(0, r.MAX_COORD * 100))
    success: bool | None = spec(r.Nullable(r.BOOLEAN), None)
    spl: float | None = spec(r.Nullable(r.Number(0, 1)), None)
    geodesic_distance: float | None = spec(r.Nullable(r.Number(0, r.MAX_COORD * 100)), None)
    target: str | None = spec(r.Nullable(r.STRING), None)
    final_pose: dict[str, float] | None = spec(NULLABLE_POSE, None)
    found_object: int | None = spec(r.Nullable(r.Integer(0, 2**31)), None)
    interrupted: bool | None = spec(r.Nullable(r.BOOLEAN), None)
    house_seed: int | None = spec(r.Nullable(r.Integer(0, r.MAX_INT)), None, omit_none=True)
    episode: int | None = spec(r.Nullable(r.Integer(0, r.MAX_INT)), None, omit_none=True)
    task_kind: str | None = spec(r.Nullable(r.STRING), None, omit_none=True)
    subgoals: int | None = spec(r.Nullable(r.Integer(0, r.MAX_STEP)), None, omit_none=True)
    subgoals_succeeded: int | None = spec(r.Nullable(r.Integer(0, r.MAX_STEP)), None,
                                          omit_none=True)
    subgoal_success_rate: float | None = spec(r.Nullable(r.Number(0, 1)), None,
                                              omit_none=True)
    extra: JSON = _extra()


@dataclass
class SubgoalRecord(Record):
    """``/doraemon/subgoal``: GOAT, one subgoal of a lifelong episode, when it ends."""

    TOPIC: ClassVar[str] = SUBGOAL
    TITLE: ClassVar[str] = "doraemon.Subgoal"
    DESCRIPTION: ClassVar[str] = (
        "GOAT: one subgoal of a lifelong episode, written when it ends. start_step..end_step "
        "are its steps (end exclusive); geodesic_distance is from its start pose.")

    index: int = spec(r.Integer(0, r.MAX_STEP))
    kind: str = spec(r.OneOf("category", "language", "image"))
    goal: str = spec(r.STRING)
    start_step: int = spec(r.STEP_NO)
    end_step: int = spec(r.STEP_NO)
    outcome: str = spec(r.STRING)
    category: str = spec(r.STRING, "")
    object_ids: list[int] = spec(r.Array(r.Integer(0, 2**31)), factory=list)
    steps: int | None = spec(r.Nullable(r.STEP_NO), None)
    start_pose: dict[str, float] | None = spec(NULLABLE_POSE, None)
    geodesic_distance: float | None = spec(r.Nullable(r.Number(0, r.MAX_COORD * 100)), None)
    path_length: float = spec(r.Number(0, r.MAX_COORD * 100), 0.0)
    success: bool | None = spec(r.Nullable(r.BOOLEAN), None)
    spl: float | None = spec(r.Nullable(r.Number(0, 1)), None)
    found_object: int | None = spec(r.Nullable(r.Integer(0, 2**31)), None)
    extra: JSON = _extra()


@dataclass
class TimingRecord(Record):
    """``/doraemon/timing``: optional wall-clock timings (``--timing``); replay ignores them."""

    TOPIC: ClassVar[str] = TIMING
    TITLE: ClassVar[str] = "doraemon.Timing"
    DESCRIPTION: ClassVar[str] = "Optional wall-clock timings (--timing); replay ignores them"

    step: int | None = spec(r.ANY, None, omit_none=True)
    extra: JSON = _extra()


RECORD_TYPES: dict[str, type[Record]] = {
    t.TOPIC: t for t in (StepRecord, VlmRecord, MemoryRecord, EmbeddingRecord, EpisodeRecord,
                         SubgoalRecord, TimingRecord)}
JSON_SCHEMAS: dict[str, JSON] = {topic: t.json_schema() for topic, t in RECORD_TYPES.items()}


def schema_bytes(topic: str) -> bytes:
    """The JSON Schema text of ``topic`` as a new log's MCAP Schema record holds it."""
    return json.dumps(JSON_SCHEMAS[topic], sort_keys=True).encode()


# -- writing a decision -----------------------------------------------------------------------
class JsonSink(Protocol):
    """What :func:`write_decision` writes to (a :class:`~doraemon_replay.log.writer.LogWriter`)."""

    def record(self, t_ns: int, record: Record) -> None: ...

    def log(self, t_ns: int, message: str, *, level: int = ...) -> None: ...


def decision_records(decision: Decision) -> list[Record]:
    """The records a decision adds before its step record, in the log's order: the retrieval
    query's embedding (step 0), the memory node added and its embedding, the rebuild."""
    out: list[Record] = []
    d = decision
    if d.query:
        out.append(EmbeddingRecord.of(-1, np.asarray(d.query["embedding"], dtype=np.float32),
                                      str(d.query["text"])))
    if d.memory_added:
        node = d.memory_added
        out.append(MemoryRecord(kind="node", step=d.step, node={
            k: v for k, v in node.items() if k != "embedding"}))
        out.append(EmbeddingRecord.of(int(node["id"]),
                                      np.asarray(node["embedding"], dtype=np.float32),
                                      str(node.get("embedded_text", node.get("caption", "")))))
    if d.rebuild:
        out.append(MemoryRecord(kind="rebuild", step=d.step, tree=d.rebuild))
    return out


def write_decision(writer: JsonSink, t_ns: int, decision: Decision, *,
                   precision_notes: bool = True) -> None:
    """Write what ``decision`` adds to the log besides its step record (embeddings, memory,
    and a ``/log`` line when precision mode switched)."""
    for rec in decision_records(decision):
        writer.record(t_ns, rec)
    d = decision
    if precision_notes and d.precision_event:
        why = d.precision.get("trigger") if d.precision_event == "on" else \
            d.precision.get("off_reason")
        writer.log(t_ns, f"step {d.step}: precision mode {d.precision_event} ({why})")


# -- the metadata -----------------------------------------------------------------------------
_SEEDS = r.Obj(optional={"house_seed": r.Nullable(r.Integer(0, r.MAX_INT)),
                         "episode_index": r.Integer(0, r.MAX_INT),
                         "episode_seed": r.Integer(0, r.MAX_INT)})
_EPISODE_SPEC = r.Obj(optional={"goal_ids": r.Array(r.Integer(0, 2**31)),
                                "geodesic_distance": r.Nullable(r.Number(0, 1e8)),
                                "start": r.Nullable(r.POSE)})
_TASK = r.Obj(optional={"category": r.Nullable(r.STRING), "instruction": r.Nullable(r.STRING)})
_VLM_META = r.Obj(optional={"backend": r.Nullable(r.STRING), "model": r.Nullable(r.STRING)})
_CAMERA = r.Obj(optional={"width": r.Integer(1, 1 << 15), "height": r.Integer(1, 1 << 15)}
                | {k: r.Number(-1e7, 1e7) for k in ("fx", "fy", "cx", "cy")})
_ABLATION = r.Obj(optional={k: r.BOOLEAN for k in (
    "dorsal_stream", "ventral_stream", "code_vlm", "nav_ensurance")})


@dataclass
class GoatTask(Record):
    """One entry of a GOAT log's metadata ``tasks``: the subgoal's goal (the world's
    :class:`~doraemon_replay.world.goals.Goal` fields: kind, category, text, object_ids, view),
    what the agent is told, and what a detector sees in an image goal's frame.

    Only ``kind`` is required: a live recorder's subgoal names no objects, and an entry an
    older 1.2 writer left short reads with the defaults (``index`` None: its position)."""

    TITLE: ClassVar[str] = "doraemon.GoatTask"
    DESCRIPTION: ClassVar[str] = (
        "GOAT: one subgoal of the metadata's tasks: the goal, what the agent is told, an image "
        "goal's perception")

    kind: str = spec(r.OneOf("category", "language", "image"))
    index: int | None = spec(r.Integer(0, r.MAX_STEP), None, omit_none=True)
    category: str = spec(r.STRING, "")
    text: str = spec(r.STRING, "", doc="the goal as a person reads it")
    object_ids: list[int] = spec(r.Array(r.Integer(0, 2**31)), factory=list,
                                 doc="every reachable instance (category), the one instance")
    view: dict[str, float] | None = spec(NULLABLE_POSE, None, doc="an image goal's camera pose")
    task: JSON | None = spec(r.Nullable(_TASK), None, doc="what the agent is told")
    goal_perception: JSON | None = spec(r.Nullable(r.Obj()), None,
                                        doc="what a detector sees in the goal image")
    extra: JSON = _extra()

    @classmethod
    def of(cls, index: int, goal: Goal, *, perception: JSON | None = None) -> GoatTask:
        """The entry of subgoal ``index``: ``goal`` and the task it gives the agent."""
        g = goal.to_dict()
        return cls(kind=g["kind"], index=index, category=g["category"], text=g["text"],
                   object_ids=g["object_ids"], view=g["view"], task=goal.task().to_dict(),
                   goal_perception=perception)

    def goal(self) -> Goal:
        """The world's goal this entry holds."""
        from doraemon_replay.world.goals import Goal

        return Goal.from_dict({"kind": self.kind, "category": self.category, "text": self.text,
                               "object_ids": self.object_ids, "view": self.view})

    def agent_task(self) -> Task:
        """What the agent is told (an entry without ``task``: the goal's category)."""
        told = self.task or {}
        instruction = told.get("instruction")
        return Task(str(told.get("category", self.category)),
                    str(instruction) if instruction is not None else None)

    @property
    def instruction(self) -> str | None:
        """The words the agent is told beyond the category (None for a category goal)."""
        return self.agent_task().instruction


@dataclass(frozen=True)
class Seeds:
    """The seeds a sim episode came from (None where a log has none: a robot's)."""

    house_seed: int | None = None
    episode_index: int | None = None
    episode_seed: int | None = None


def _json_text(value: Any) -> str:
    return json.dumps(value, sort_keys=True, separators=(",", ":"), allow_nan=False)


# What Metadata.checked found for metadata texts seen before (a field's text that passed,
# a config text's config), a few of each: the logs of one recording repeat them.
_PASSED: dict[tuple[str, str], bool] = {}
_CONFIGS: dict[str, Config] = {}
_REMEMBERED = 64


def _remember(cache: dict[Any, Any], key: Any, value: Any) -> None:
    if len(cache) >= _REMEMBERED:
        cache.clear()
    cache[key] = value


@dataclass
class Metadata:
    """The ``doraemon.episode`` metadata record. MCAP metadata values are strings: the fields
    with a rule hold JSON text in the file (:meth:`to_mcap`, :meth:`from_mcap`)."""

    schema_version: str = spec(r.STRING)
    toolkit_version: str = spec(r.STRING)
    source: str = spec(r.OneOf("sim", "robot", "ros2"), "sim")
    config: JSON | None = spec(r.Obj(), None)
    config_hash: str | None = spec(r.STRING, None)
    preset: str | None = spec(r.STRING, None)
    house: JSON | None = spec(r.Nullable(r.Obj()), None)
    episode: JSON | None = spec(r.Nullable(_EPISODE_SPEC), None)
    task: JSON | None = spec(r.Nullable(_TASK), None)
    seeds: JSON | None = spec(r.Nullable(_SEEDS), None)
    vlm: JSON | None = spec(r.Nullable(_VLM_META), None)
    embedder: str | None = spec(r.STRING, None)
    camera: JSON | None = spec(r.Nullable(_CAMERA), None)
    ablation: JSON | None = spec(r.Nullable(_ABLATION), None)
    robot: JSON | None = spec(r.Nullable(r.Obj()), None)
    provenance: JSON | None = spec(r.Nullable(r.Obj()), None)
    task_kind: str | None = spec(r.STRING, None)
    tasks: list[JSON] | None = spec(r.Nullable(r.Array(GoatTask.rule())), None,
                                    doc="GOAT: the subgoal sequence (GoatTask entries)")
    extra: dict[str, Any] = _extra()  # plain-string keys: recovered*, agent_pass*, ...

    JSON_FIELDS: ClassVar[tuple[str, ...]] = (
        "config", "house", "episode", "task", "seeds", "vlm", "camera", "robot", "provenance",
        "ablation", "tasks")

    # -- building ---------------------------------------------------------------------------
    @classmethod
    def of(cls, *, source: str, config: Config, **fields_: Any) -> Metadata:
        """A new log's metadata: the toolkit's version and schema, the config and its digest."""
        from doraemon_replay import __version__
        from doraemon_replay.log.schema import SCHEMA_VERSION

        return cls(schema_version=SCHEMA_VERSION, toolkit_version=__version__, source=source,
                   config=config.to_dict(), config_hash=config.hash(), preset=config.preset,
                   **fields_)

    def to_mcap(self) -> dict[str, str]:
        """The MCAP metadata: one JSON encoding (sorted keys, compact); None fields left out."""
        out: dict[str, str] = {}
        for f in _record_fields(Metadata):
            value = getattr(self, f.name)
            if value is None:
                continue
            out[f.name] = _json_text(value) if f.name in self.JSON_FIELDS else str(value)
        out.update({k: v if isinstance(v, str) else _json_text(v)
                    for k, v in self.extra.items()})
        return dict(sorted(out.items()))

    @classmethod
    def decode(cls, raw: Mapping[str, str]) -> dict[str, Any]:
        """The MCAP strings with the JSON fields parsed (text that is not JSON stays text)."""
        out: dict[str, Any] = {}
        for key, value in raw.items():
            if key in cls.JSON_FIELDS:
                try:
                    out[key] = json.loads(value)
                except (json.JSONDecodeError, RecursionError):  # too deep to be ours
                    out[key] = value
            else:
                out[key] = value
        return out

    @classmethod
    def from_mcap(cls, raw: Mapping[str, str]) -> Metadata:
        return cls.from_json(cls.decode(raw))

    def to_json(self) -> JSON:
        """The metadata decoded: JSON fields as values, None fields left out."""
        out = {f.name: getattr(self, f.name) for f in _record_fields(Metadata)
               if getattr(self, f.name) is not None}
        return {**out, **self.extra}

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> Metadata:
        """Tolerant: a field of the wrong shape (an unvalidated, edited log) reads as absent."""
        kwargs: JSON = {}
        extra: JSON = {}
        for f in _record_fields(Metadata):
            if f.name not in data:
                continue
            value = data[f.name]
            if f.name in cls.JSON_FIELDS:
                want: type[Any] = list if f.name == "tasks" else dict
                kwargs[f.name] = value if isinstance(value, want) else None
            else:
                kwargs[f.name] = value if isinstance(value, str) else str(value)
        known = {f.name for f in _record_fields(Metadata)}
        extra = {k: v for k, v in data.items() if k not in known}
        kwargs.setdefault("schema_version", "0")
        kwargs.setdefault("toolkit_version", "?")
        return cls(**kwargs, extra=extra)

    @staticmethod
    def problems(decoded: Mapping[str, Any]) -> list[str]:
        """What is wrong with the decoded metadata (empty when fine)."""
        return Metadata.checked(decoded)[0]

    @staticmethod
    def checked(decoded: Mapping[str, Any], texts: Mapping[str, str] | None = None
                ) -> tuple[list[str], Config | None]:
        """:meth:`problems`, and the agent config that checking built (None without one or
        when it is bad), so a reader need not build it twice.

        ``texts``: the MCAP strings ``decoded`` was decoded from (:meth:`decode`). A field
        whose text passed before passes again without a check, and a config text built
        before gives that same (frozen) config: the logs of one recording share their
        config and house, and checking them was half the cost of opening a log.
        """
        out = []
        config = None
        for f in _record_fields(Metadata):
            if f.name not in decoded or f.name not in Metadata.JSON_FIELDS:
                continue
            text = texts.get(f.name) if texts is not None else None
            if text is not None and (f.name, text) in _PASSED:
                continue
            rule, value = f.metadata["rule"], decoded[f.name]
            try:
                if rule.ok(value):  # the fast path; the raising check words what is wrong
                    if text is not None:
                        _remember(_PASSED, (f.name, text), True)
                    continue
            except RecursionError:
                pass
            try:
                rule.check(value, f.name)
            except r.Bad as exc:
                out.append(f"metadata {exc}")
        if isinstance(decoded.get("config"), dict):
            from doraemon_replay.config import Config
            from doraemon_replay.errors import DoraemonError

            text = texts.get("config") if texts is not None else None
            config = _CONFIGS.get(text) if text is not None else None
            if config is None:
                try:
                    config = Config.from_dict(decoded["config"])
                except DoraemonError as exc:
                    out.append(f"metadata config: {exc}")
                except (TypeError, ValueError, KeyError, AttributeError) as exc:
                    out.append(f"metadata config: {type(exc).__name__}: {exc}")
                else:
                    if text is not None:
                        _remember(_CONFIGS, text, config)
        return out, config

    # -- typed accessors --------------------------------------------------------------------
    def logged_config(self) -> Config | None:
        """The agent config the log was recorded with (None when it holds none)."""
        from doraemon_replay.config import Config

        return Config.from_dict(self.config) if self.config is not None else None

    def config_or_default(self) -> Config:
        from doraemon_replay.config import Config

        return self.logged_config() or Config()

    def task_of(self) -> Task | None:
        """The task (a GOAT log: its first subgoal's); None without a category."""
        task = self.task or {}
        category = task.get("category")
        if not category:
            return None
        instruction = task.get("instruction")
        return Task(str(category), str(instruction) if instruction else None)

    def seeds_of(self) -> Seeds:
        seeds, ep = self.seeds or {}, self.episode or {}
        house = seeds.get("house_seed", ep.get("house_seed"))
        index = seeds.get("episode_index", ep.get("index"))
        seed = seeds.get("episode_seed", ep.get("seed"))
        return Seeds(_int_or_none(house), _int_or_none(index), _int_or_none(seed))

    def house_spec(self) -> HouseSpec | None:
        """The house spec of a sim log; a malformed one raises ``ValueError``."""
        from doraemon_replay.world.spec import HouseSpec

        if self.house is None:
            return None
        try:
            return HouseSpec.from_dict(self.house)
        except (TypeError, KeyError, AttributeError) as exc:
            raise ValueError(f"{type(exc).__name__}: {exc}") from None

    def sim_episode(self) -> Episode | None:
        """The sim episode (house seed, index, seed, start, task, goals); None for a robot's."""
        from doraemon_replay.world.episodes import Episode

        return Episode.from_dict(self.episode) if self.episode is not None else None

    def goat_episode(self) -> GoatEpisode | None:
        """A GOAT log's lifelong episode; None for any other log."""
        from doraemon_replay.world.goat import GoatEpisode

        if self.task_kind != "goat" or self.episode is None:
            return None
        return GoatEpisode.from_dict(self.episode)

    def intrinsics(self) -> CameraIntrinsics | None:
        """The camera's intrinsics as recorded (None when the log names none)."""
        c = self.camera
        if c is None:
            return None
        return CameraIntrinsics(int(c["width"]), int(c["height"]), float(c["fx"]),
                                float(c["fy"]), float(c["cx"]), float(c["cy"]))

    def goal_ids(self) -> list[int]:
        return [int(g) for g in (self.episode or {}).get("goal_ids", [])]

    def goat_tasks(self) -> list[GoatTask]:
        """A GOAT log's subgoal sequence; empty for an ObjectNav log. An entry that is no
        object or names no kind (an unvalidated, edited log) is left out."""
        out = []
        for t in self.tasks or []:
            if isinstance(t, dict) and isinstance(t.get("kind"), str):
                out.append(GoatTask.from_json(t))
        return out

    @property
    def is_goat(self) -> bool:
        return self.task_kind == "goat" and bool(self.goat_tasks())

    @property
    def vlm_backend(self) -> str | None:
        value = (self.vlm or {}).get("backend")
        return str(value) if value is not None else None

    @property
    def vlm_model(self) -> str | None:
        value = (self.vlm or {}).get("model")
        return str(value) if value is not None else None

    @property
    def recovered(self) -> bool:
        return str(self.extra.get("recovered", "false")) == "true"

    def note(self, key: str, default: str = "") -> str:
        """A plain-string key outside the documented fields (``recovered_from``, ...)."""
        return str(self.extra.get(key, default))

    def with_(self, **changes: Any) -> Metadata:
        """A copy with these fields (or ``extra`` keys) changed."""
        known = {f.name for f in _record_fields(Metadata)}
        extra = {**self.extra, **{k: v for k, v in changes.items() if k not in known}}
        return dataclasses.replace(self, **{k: v for k, v in changes.items() if k in known},
                                   extra=extra)


def _int_or_none(value: Any) -> int | None:
    return int(value) if isinstance(value, int) and not isinstance(value, bool) else None
