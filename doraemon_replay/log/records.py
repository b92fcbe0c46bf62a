"""The records of an episode log, one msgspec ``Struct`` each: their fields, checks and schema.

Every JSON record a log holds (``docs/log-format.md``), each shape nested in one
(the action, a candidate, the stuck signals, the retrieval, a memory node, the
hierarchy, the decision) and the ``doraemon.episode`` metadata is a typed
``Struct`` here, and that class is the one definition of it:

- the reader decodes a record straight into its type (:func:`decode`): msgspec
  checks the types, the ranges (``Meta(ge=..., le=...)`` on every number, so a
  NaN or an infinity never passes) and the cross-field rules (``__post_init__``),
  and names the field that breaks one (``$.pose.x``);
- the JSON Schema a new log carries in its MCAP Schema records is generated from
  the same classes (:meth:`Record.json_schema`).

Adding a field is one line in one class: ``spl: Ratio | None = None``.

``to_json`` gives the record as written (our writer sorts the keys);
``from_json`` reads a decoded dict, tolerating older shapes: a field a 1.0 or 1.1
log lacks takes its default, and keys this version does not know are kept in
``extra`` and written back unchanged (nested shapes drop a key they do not know).
Fields named in ``OMIT_NONE`` are left out when None (``subgoal`` of an ObjectNav
step, the GOAT fields of an episode); an ``UNSET`` field is left out until set (a
key older writers wrote only sometimes, as the decision's ``precision_event``).

The decision is written here too (:func:`write_decision`), so every producer
(the sim recorder, the live API, the agent pass) writes it the same way.
"""

from __future__ import annotations

import base64
import binascii
import json
from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Annotated, Any, ClassVar, Literal, Protocol

import msgspec
import numpy as np
from msgspec import UNSET, Meta, Struct, UnsetType

from doraemon_replay.log.schema import (
    EMBEDDING,
    EPISODE,
    MEMORY,
    STEP,
    SUBGOAL,
    TIMING,
)
from doraemon_replay.types import CameraIntrinsics, Decision, Pose, Task

# The typed-record base, its value types and the VLM record live with the VLM layer (the
# response cache below the log builds VLM records); every other record is built on them here,
# and the log re-exports them under its own name.
from doraemon_replay.vlm.record import JSON as JSON
from doraemon_replay.vlm.record import MAX_INT as MAX_INT
from doraemon_replay.vlm.record import MAX_NUMBER as MAX_NUMBER
from doraemon_replay.vlm.record import MAX_STEP as MAX_STEP
from doraemon_replay.vlm.record import Injected as Injected
from doraemon_replay.vlm.record import Record as Record
from doraemon_replay.vlm.record import StepNo as StepNo
from doraemon_replay.vlm.record import TokenCounts as TokenCounts
from doraemon_replay.vlm.record import VlmRecord as VlmRecord
from doraemon_replay.vlm.record import finite_problem as finite_problem
from doraemon_replay.vlm.record import require_finite as _finite
from doraemon_replay.vlm.record import worded as worded

if TYPE_CHECKING:
    from doraemon_replay.config import Config
    from doraemon_replay.world.episodes import Episode
    from doraemon_replay.world.goals import Goal
    from doraemon_replay.world.goat import GoatEpisode
    from doraemon_replay.world.spec import HouseSpec

MAX_COORD = 1e6  # metres; anything further is not a house or a robot's run
MAX_EMBEDDING_DIM = 1 << 16

# -- the value types: every number bounded (so finite; more in vlm/record.py) -----------------
TimeNs = Annotated[int, Meta(ge=0, le=MAX_INT)]
Int64 = Annotated[int, Meta(ge=-MAX_INT, le=MAX_INT)]
Seed = Annotated[int, Meta(ge=0, le=MAX_INT)]
NodeId = Annotated[int, Meta(ge=0, le=10**9)]
ObjectId = Annotated[int, Meta(ge=0, le=2**31)]
CandidateId = Annotated[int, Meta(ge=0, le=10**6)]
Chosen = Annotated[int, Meta(ge=-1, le=10**6)]
Vote = Annotated[int, Meta(ge=0, le=1)]
Level = Annotated[int, Meta(ge=0, le=3)]
Coord = Annotated[float, Meta(ge=-MAX_COORD, le=MAX_COORD)]
Angle = Annotated[float, Meta(ge=-1e3, le=1e3)]  # radians; unwrapped yaw never grows to 1e3
Radius = Annotated[float, Meta(ge=-1e3, le=1e3)]
Unit = Annotated[float, Meta(ge=-MAX_NUMBER, le=MAX_NUMBER)]
Distance = Annotated[float, Meta(ge=0, le=MAX_COORD * 100)]
Ratio = Annotated[float, Meta(ge=0, le=1)]
Pixel = Annotated[float, Meta(ge=-1e7, le=1e7)]
Point = Annotated[list[Coord], Meta(min_length=2, max_length=2)]
GoalKind = Literal["category", "language", "image"]


class Shape(Struct, kw_only=True):
    """A shape nested in a record (decoded with it; a key it does not know is dropped)."""

    def to_json(self) -> JSON:
        out: JSON = msgspec.to_builtins(self)
        return out


# -- the nested shapes --------------------------------------------------------------------------
class PoseRecord(Shape):
    """A pose as logged: metres, radians (counter-clockwise)."""

    x: Coord
    y: Coord
    z: Coord
    yaw: Angle

    @classmethod
    def of(cls, pose: Pose) -> PoseRecord:
        return cls(x=pose.x, y=pose.y, z=pose.z, yaw=pose.yaw)

    def pose(self) -> Pose:
        return Pose(float(self.x), float(self.y), float(self.z), float(self.yaw))


class ActionRecord(Shape):
    type: Literal["move", "turn_around", "stop", "escape"]
    r: Radius = 0.0
    theta: Angle = 0.0


class Candidate(Shape):
    id: CandidateId
    kind: str
    r: Radius = 0.0
    theta: Angle = 0.0
    r_free: Annotated[float, Meta(ge=-1e3, le=1e6)] = 0.0
    endpoint_xy: Point | None = None
    endpoint_px: Annotated[list[Pixel], Meta(min_length=2, max_length=2)] | None = None
    explored: bool | None = None


class Ranked(Shape):
    """One memory node the retrieval ranked, with its score's terms."""

    id: str
    score: Unit
    sem: Unit = 0.0
    spa: Unit = 0.0
    key: Unit = 0.0
    time: Unit = 0.0
    level: Level = 0


class Retrieval(Shape):
    best: Unit | None = None
    ranked: list[Ranked] | None = None
    expanded: list[list[Ranked]] | None = None
    failed: bool | None = None


class Stuck(Shape):
    """The stuck signals (the step record's copy adds the escape taken)."""

    eta: Unit | None = None
    rho: Unit | None = None
    score: Unit | None = None
    area_gain: Unit | None = None
    flag: bool | None = None
    rho_infinite: bool | None = None
    escape: str | UnsetType | None = UNSET


class Escape(Shape):
    kind: str
    action: Any = None

    def __post_init__(self) -> None:
        _finite(action=self.action)


class Fallback(Shape):
    reason: str
    chosen: Int64 | None = None


class Precision(Shape):
    active: bool
    trigger: str | None = None
    step: StepNo | UnsetType | None = UNSET
    off_step: StepNo | UnsetType | None = UNSET
    off_reason: str | UnsetType | None = UNSET


class Node(Shape):
    """A memory node (its embedding is on ``/doraemon/embedding``)."""

    id: NodeId
    x: Coord
    y: Coord
    neighbors: list[NodeId] = []
    step: StepNo | None = None
    yaw: Angle = 0.0
    caption: str | None = None
    embedded_text: str | None = None
    keywords: list[str] | None = None
    target_likelihood: Unit | None = None
    t_s: Unit | None = None


class TreeNode(Shape):
    id: str
    hull: list[Point] | None = None
    x: Coord = 0.0
    y: Coord = 0.0
    level: Level = 0
    children: list[str] | None = None
    label: str | None = None
    keywords: list[str] | None = None
    step: StepNo | None = None
    t_s: Unit | None = None


class Tree(Shape):
    """The memory hierarchy after a rebuild."""

    nodes: list[TreeNode]
    root: str | None = None
    built_at_step: StepNo | None = None
    n_observations: Int64 | None = None


class Query(Shape):
    """The retrieval query (its embedding is on ``/doraemon/embedding``, node -1)."""

    text: str


class DecisionRecord(Shape):
    """The agent's full decision as a step record holds it (replay compares it)."""

    step: StepNo | None = None
    t_ns: TimeNs | None = None
    pose: PoseRecord | None = None
    action: ActionRecord | None = None
    candidates: list[Candidate] | None = None
    chosen: Chosen | None = None
    escape: Escape | None = None
    fallback: Fallback | None = None
    flags: list[str] | None = None
    graph: JSON | None = None
    memory_added: Node | None = None
    precision: Precision | None = None
    query: Query | None = None
    retrieval: Retrieval | None = None
    stop_reason: str | None = None
    stop_vote: Vote | None = None
    stop_votes: list[Vote] | None = None
    stuck: Stuck | None = None
    vlm: list[str] | None = None
    rebuild: JSON | UnsetType | None = UNSET
    precision_event: Literal["on", "off"] | UnsetType | None = UNSET

    def __post_init__(self) -> None:
        _finite(graph=self.graph, rebuild=self.rebuild if self.rebuild is not UNSET else None)


# -- the per-step records ---------------------------------------------------------------------
# 1.0-1.3 wrote the decision's summary beside it; a 1.4 step has a summary key only where the
# step's own differs from its decision's (an agent pass over a robot's run).
_OWN = Meta(description="the step's own, where it differs from decision's (1.0-1.3: always "
            "written, a copy of decision's); absent: decision's stands",
            extra_json_schema={"deprecated": True})


class StepRecord(Record):
    """``/doraemon/step``: one agent step.

    The decision's summary (``action``, ``candidates``, ``chosen``, ``stop_votes``,
    ``precision_mode``, ``stuck``, ``retrieval``) is read through properties: from the
    step's own key when the record has one (every 1.0-1.3 step, whose keys are kept as
    read; an agent pass's step, which did not act on its decision), else from ``decision``
    (format 1.4 writes it there only). A consumer gets the same values from any version.
    """

    TOPIC: ClassVar[str] = STEP
    TITLE: ClassVar[str] = "doraemon.Step"
    DESCRIPTION: ClassVar[str] = (
        "One agent step: the pose the observation was taken from, the decision, and what the "
        "world did with it. Metres, radians (counter-clockwise), sim-time nanoseconds.")
    OMIT_NONE: ClassVar[frozenset[str]] = frozenset({"subgoal", "stamp_ns"})

    step: StepNo
    t_ns: TimeNs
    pose: PoseRecord
    pose_after: PoseRecord | None = None
    moved: Annotated[float, Meta(ge=0, le=MAX_COORD)] | None = None
    collided: bool | None = None
    camera_pose: Annotated[list[Coord], Meta(
        min_length=16, max_length=16,
        description="4x4 world-from-camera, row-major, OpenCV axes (x right, y down, "
                    "z forward)")] | None = None
    visible_objects: list[ObjectId] | None = None
    decision: Annotated[DecisionRecord, Meta(
        description="the agent's full Decision (replay compares it)")] | None = None
    subgoal: Annotated[int, Meta(ge=-1, le=MAX_STEP,
                                 description="GOAT: the subgoal this step belongs to")
                       ] | None = None
    stamp_ns: Annotated[Int64, Meta(
        description="ROS 2 import: the bag's own stamp of this step")] | None = None
    # The step's own summary keys (UNSET: the record has none, the decision's stand).
    own_action: Annotated[ActionRecord | None, _OWN] | UnsetType = \
        msgspec.field(default=UNSET, name="action")
    own_candidates: Annotated[list[Candidate] | None, _OWN] | UnsetType = \
        msgspec.field(default=UNSET, name="candidates")
    own_chosen: Annotated[Chosen | None, _OWN] | UnsetType = \
        msgspec.field(default=UNSET, name="chosen")
    own_stop_votes: Annotated[list[Vote] | None, _OWN] | UnsetType = \
        msgspec.field(default=UNSET, name="stop_votes")
    own_precision_mode: Annotated[bool | None, _OWN] | UnsetType = \
        msgspec.field(default=UNSET, name="precision_mode")
    own_stuck: Annotated[Stuck | None, _OWN] | UnsetType = \
        msgspec.field(default=UNSET, name="stuck")
    own_retrieval: Annotated[Retrieval | None, _OWN] | UnsetType = \
        msgspec.field(default=UNSET, name="retrieval")

    @property
    def action(self) -> ActionRecord | None:
        own, d = self.own_action, self.decision
        return (d.action if d is not None else None) if own is UNSET else own

    @property
    def candidates(self) -> list[Candidate] | None:
        own, d = self.own_candidates, self.decision
        return (d.candidates if d is not None else None) if own is UNSET else own

    @property
    def chosen(self) -> int | None:
        own, d = self.own_chosen, self.decision
        return (d.chosen if d is not None else None) if own is UNSET else own

    @property
    def stop_votes(self) -> list[int] | None:
        own, d = self.own_stop_votes, self.decision
        return (d.stop_votes if d is not None else None) if own is UNSET else own

    @property
    def precision_mode(self) -> bool | None:
        """Whether precision mode was on (None: the step has no decision)."""
        own, d = self.own_precision_mode, self.decision
        if own is not UNSET:
            return own
        if d is None:
            return None
        return bool(d.precision.active) if d.precision is not None else False

    @property
    def stuck(self) -> Stuck | None:
        """The stuck signals, with the kind of the escape taken (None: none) in ``escape``."""
        own, d = self.own_stuck, self.decision
        if own is not UNSET:
            return own
        if d is None or d.stuck is None:
            return None
        return msgspec.structs.replace(d.stuck, escape=d.escape.kind if d.escape else None)

    @property
    def retrieval(self) -> Retrieval | None:
        own, d = self.own_retrieval, self.decision
        return (d.retrieval if d is not None else None) if own is UNSET else own

    def open_loop(self, decision: DecisionRecord | None) -> StepRecord:
        """This step with a ``decision`` it did not act on (an agent pass over a robot's
        run): the step keeps its own action, candidates, arrow, votes and precision mode;
        its stuck signals and retrieval are the decision's."""
        return msgspec.structs.replace(
            self, decision=decision, own_action=self.action, own_candidates=self.candidates,
            own_chosen=self.chosen, own_stop_votes=self.stop_votes,
            own_precision_mode=self.precision_mode, own_stuck=UNSET, own_retrieval=UNSET)

    def camera_matrix(self) -> np.ndarray:
        """The 4x4 world-from-camera transform (identity when the step has none)."""
        if not self.camera_pose:
            return np.eye(4)
        return np.array(self.camera_pose, dtype=np.float64).reshape(4, 4)


def step_record(*, step: int, t_ns: int, pose: Pose, decision: Decision | None = None,
                pose_after: Pose | None = None, moved: float | None = None,
                collided: bool | None = None, t_world_camera: np.ndarray | None = None,
                visible_objects: list[int] | None = None, subgoal: int | None = None,
                stamp_ns: int | None = None) -> StepRecord:
    """The step record every producer writes (format 1.4): the step's pose and outcome, and
    the decision as replay compares it; its summary is read from there (:class:`StepRecord`)."""
    d = msgspec.convert(decision.as_logged(), DecisionRecord) if decision is not None else None
    return StepRecord(
        step=step, t_ns=t_ns, pose=PoseRecord.of(pose),
        pose_after=PoseRecord.of(pose_after) if pose_after is not None else None,
        moved=moved, collided=collided,
        camera_pose=[float(v) for v in t_world_camera.reshape(-1)]
        if t_world_camera is not None else None,
        visible_objects=visible_objects, decision=d, subgoal=subgoal, stamp_ns=stamp_ns)


class MemoryRecord(Record):
    """``/doraemon/memory``: a node added (``kind`` node) or a hierarchy rebuild (rebuild)."""

    TOPIC: ClassVar[str] = MEMORY
    TITLE: ClassVar[str] = "doraemon.Memory"
    DESCRIPTION: ClassVar[str] = ("A memory node added (kind=node) or a hierarchy rebuild "
                                  "(kind=rebuild)")
    OMIT_NONE: ClassVar[frozenset[str]] = frozenset({"node", "tree"})
    SCHEMA_RULES: ClassVar[JSON] = {"allOf": [
        {"if": {"properties": {"kind": {"const": kind}}}, "then": {"required": [key]}}
        for kind, key in (("node", "node"), ("rebuild", "tree"))]}

    kind: Literal["node", "rebuild"]
    step: StepNo
    node: Node | None = None
    tree: Tree | None = None

    def __post_init__(self) -> None:
        if self.kind == "node" and self.node is None:
            raise ValueError("node: missing (a memory record of kind node holds its node)")
        if self.kind == "rebuild" and self.tree is None:
            raise ValueError("tree: missing (a memory record of kind rebuild holds its tree)")


class EmbeddingRecord(Record):
    """``/doraemon/embedding``: a node's embedding (node -1: the retrieval query), exact."""

    TOPIC: ClassVar[str] = EMBEDDING
    TITLE: ClassVar[str] = "doraemon.Embedding"
    DESCRIPTION: ClassVar[str] = "A node's embedding, exact: little-endian float32, base64"
    OMIT_NONE: ClassVar[frozenset[str]] = frozenset({"text"})

    node: Annotated[int, Meta(ge=-1, le=10**9)]
    dim: Annotated[int, Meta(ge=1, le=MAX_EMBEDDING_DIM)]
    dtype: Literal["float32"]
    data_b64: str
    text: Annotated[str, Meta(description="exactly what was embedded")] | None = None

    def __post_init__(self) -> None:
        try:
            size = len(base64.b64decode(self.data_b64, validate=True))
        except (binascii.Error, ValueError):
            raise ValueError("data_b64: not valid base64") from None
        if size != 4 * self.dim:
            raise ValueError(f"data_b64: {size} bytes do not hold dim={self.dim} float32 values")

    @classmethod
    def of(cls, node: int, vector: np.ndarray, text: str) -> EmbeddingRecord:
        """``node`` -1 is the retrieval query; ``text`` is exactly what was embedded."""
        v = np.ascontiguousarray(vector, dtype="<f4")
        return cls(node=int(node), dim=int(v.size), dtype="float32",
                   data_b64=base64.b64encode(v.tobytes()).decode("ascii"), text=text)

    def vector(self) -> np.ndarray:
        return np.frombuffer(base64.b64decode(self.data_b64), dtype="<f4").astype(np.float32)


class EpisodeRecord(Record):
    """``/doraemon/episode``: once, at the end of the episode."""

    TOPIC: ClassVar[str] = EPISODE
    TITLE: ClassVar[str] = "doraemon.Episode"
    DESCRIPTION: ClassVar[str] = "Once, at the end of the episode."
    OMIT_NONE: ClassVar[frozenset[str]] = frozenset({
        "house_seed", "episode", "task_kind", "subgoals", "subgoals_succeeded",
        "subgoal_success_rate"})

    steps: Annotated[int, Meta(ge=0, le=MAX_STEP)]
    stop_reason: str
    path_length: Distance
    success: bool | None = None
    spl: Ratio | None = None
    geodesic_distance: Distance | None = None
    target: str | None = None
    final_pose: PoseRecord | None = None
    found_object: ObjectId | None = None
    interrupted: bool | None = None
    house_seed: Seed | None = None
    episode: Seed | None = None
    task_kind: str | None = None
    subgoals: StepNo | None = None
    subgoals_succeeded: StepNo | None = None
    subgoal_success_rate: Ratio | None = None


class SubgoalRecord(Record):
    """``/doraemon/subgoal``: GOAT, one subgoal of a lifelong episode, when it ends."""

    TOPIC: ClassVar[str] = SUBGOAL
    TITLE: ClassVar[str] = "doraemon.Subgoal"
    DESCRIPTION: ClassVar[str] = (
        "GOAT: one subgoal of a lifelong episode, written when it ends. start_step..end_step "
        "are its steps (end exclusive); geodesic_distance is from its start pose.")

    index: StepNo
    kind: GoalKind
    goal: str
    start_step: StepNo
    end_step: StepNo
    outcome: str
    category: str = ""
    object_ids: list[ObjectId] = []  # noqa: RUF012 (a msgspec field)
    steps: StepNo | None = None
    start_pose: PoseRecord | None = None
    geodesic_distance: Distance | None = None
    path_length: Distance = 0.0
    success: bool | None = None
    spl: Ratio | None = None
    found_object: ObjectId | None = None


class TimingRecord(Record):
    """``/doraemon/timing``: optional wall-clock timings (``--timing``); replay ignores them."""

    TOPIC: ClassVar[str] = TIMING
    TITLE: ClassVar[str] = "doraemon.Timing"
    DESCRIPTION: ClassVar[str] = "Optional wall-clock timings (--timing); replay ignores them"
    OMIT_NONE: ClassVar[frozenset[str]] = frozenset({"step"})

    step: StepNo | None = None


RECORD_TYPES: dict[str, type[Record]] = {
    t.TOPIC: t for t in (StepRecord, VlmRecord, MemoryRecord, EmbeddingRecord, EpisodeRecord,
                         SubgoalRecord, TimingRecord)}
JSON_SCHEMAS: dict[str, JSON] = {topic: t.json_schema() for topic, t in RECORD_TYPES.items()}
DECODERS: dict[str, msgspec.json.Decoder[Any]] = {
    topic: msgspec.json.Decoder(t) for topic, t in RECORD_TYPES.items()}


def schema_bytes(topic: str) -> bytes:
    """The JSON Schema text of ``topic`` as a new log's MCAP Schema record holds it."""
    return json.dumps(JSON_SCHEMAS[topic], sort_keys=True).encode()


def decode(topic: str, data: bytes | memoryview) -> Record:
    """The record of ``topic`` in the JSON text ``data``, checked: msgspec's typed decoder,
    in C. A record with keys this version does not know is decoded again to keep them in
    ``extra``. Raises ``msgspec.ValidationError`` (a broken rule, naming its field) or
    ``msgspec.DecodeError`` (text that is not strict JSON: a NaN, a cut record)."""
    try:
        decoded: Record = DECODERS[topic].decode(data)
        return decoded
    except msgspec.ValidationError as exc:
        if not str(exc).startswith("Object contains unknown field") or " - at `" in str(exc):
            raise
    rec: Record = RECORD_TYPES[topic].from_json(msgspec.json.decode(data))
    return rec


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
        out.append(MemoryRecord(kind="node", step=d.step, node=msgspec.convert(
            {k: v for k, v in node.items() if k != "embedding"}, Node)))
        out.append(EmbeddingRecord.of(int(node["id"]),
                                      np.asarray(node["embedding"], dtype=np.float32),
                                      str(node.get("embedded_text", node.get("caption", "")))))
    if d.rebuild:
        out.append(MemoryRecord(kind="rebuild", step=d.step,
                                tree=msgspec.convert(d.rebuild, Tree)))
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
# Each JSON field's shape, and the one place a producer builds it from (``SeedsSpec.of``,
# ``CameraSpec.of``, ...): every producer passes these to ``Metadata.of``/``with_``.
class SeedsSpec(Shape):
    house_seed: Seed | None = None
    episode_index: Seed = 0
    episode_seed: Seed = 0

    @classmethod
    def of(cls, episode: Episode) -> SeedsSpec:
        """The seeds a sim episode came from."""
        return cls(house_seed=episode.house_seed, episode_index=episode.index,
                   episode_seed=episode.seed)


class EpisodeSpec(Shape):
    """What the readers rely on in the metadata's sim episode (it holds more: the world's
    :class:`~doraemon_replay.world.episodes.Episode`)."""

    goal_ids: list[ObjectId] = []
    geodesic_distance: Annotated[float, Meta(ge=0, le=1e8)] | None = None
    start: PoseRecord | None = None


class TaskSpec(Shape):
    category: str | None = None
    instruction: str | None = None

    @classmethod
    def of(cls, task: Task | str | None) -> TaskSpec:
        """What the agent is told: a task, or a bare category (None: a robot's run with none)."""
        if isinstance(task, Task):
            return cls(category=task.category, instruction=task.instruction)
        return cls(category=task, instruction=None)


class VlmSpec(Shape):
    backend: str | None = None
    model: str | None = None
    note: Annotated[str, Meta(description="what answered, as a person reads it")] | None = None


class CameraSpec(Shape):
    width: Annotated[int, Meta(ge=1, le=1 << 15)] = 1
    height: Annotated[int, Meta(ge=1, le=1 << 15)] = 1
    fx: Pixel = 0.0
    fy: Pixel = 0.0
    cx: Pixel = 0.0
    cy: Pixel = 0.0

    @classmethod
    def of(cls, intrinsics: CameraIntrinsics) -> CameraSpec:
        i = intrinsics
        return cls(width=i.width, height=i.height, fx=i.fx, fy=i.fy, cx=i.cx, cy=i.cy)


class AblationSpec(Shape):
    dorsal_stream: bool = True
    ventral_stream: bool = True
    code_vlm: bool = True
    nav_ensurance: bool = True

    @classmethod
    def of(cls, config: Config) -> AblationSpec:
        """The config's ablation switches."""
        a = config.ablation
        return cls(dorsal_stream=a.dorsal_stream, ventral_stream=a.ventral_stream,
                   code_vlm=a.code_vlm, nav_ensurance=a.nav_ensurance)


class FreeForm(Shape):
    """A metadata object of its producer's own shape (config, house, robot, provenance)."""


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
    OMIT_NONE: ClassVar[frozenset[str]] = frozenset({"index"})

    kind: GoalKind
    index: StepNo | None = None
    category: str = ""
    text: Annotated[str, Meta(description="the goal as a person reads it")] = ""
    object_ids: Annotated[list[ObjectId], Meta(
        description="every reachable instance (category), the one instance")] = []  # noqa: RUF012 (a msgspec field)
    view: Annotated[PoseRecord, Meta(description="an image goal's camera pose")] | None = None
    task: Annotated[TaskSpec, Meta(description="what the agent is told")] | None = None
    goal_perception: Annotated[JSON, Meta(description="what a detector sees in the goal image")
                               ] | None = None

    def __post_init__(self) -> None:
        _finite(goal_perception=self.goal_perception)

    @classmethod
    def of(cls, index: int, goal: Goal, *, perception: JSON | None = None) -> GoatTask:
        """The entry of subgoal ``index``: ``goal`` and the task it gives the agent."""
        g = goal.to_dict()
        return msgspec.convert({"kind": g["kind"], "index": index, "category": g["category"],
                                "text": g["text"], "object_ids": g["object_ids"],
                                "view": g["view"], "task": goal.task().to_dict(),
                                "goal_perception": perception}, cls)

    def goal(self) -> Goal:
        """The world's goal this entry holds."""
        from doraemon_replay.world.goals import Goal

        return Goal.from_dict({"kind": self.kind, "category": self.category, "text": self.text,
                               "object_ids": self.object_ids,
                               "view": self.view.to_json() if self.view else None})

    def agent_task(self) -> Task:
        """What the agent is told (an entry without ``task``: the goal's category)."""
        told = self.task or TaskSpec()
        return Task(str(told.category if told.category is not None else self.category),
                    str(told.instruction) if told.instruction is not None else None)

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


class Metadata(Struct, kw_only=True):
    """The ``doraemon.episode`` metadata record. MCAP metadata values are strings: the fields
    named in ``JSON_FIELDS`` hold JSON text in the file (:meth:`to_mcap`, :meth:`from_mcap`),
    each checked against its shape in ``SHAPES`` (:meth:`checked`)."""

    schema_version: str
    toolkit_version: str
    source: str = "sim"  # sim, robot or ros2
    config: JSON | None = None
    config_hash: str | None = None
    preset: str | None = None
    house: JSON | None = None
    episode: JSON | None = None
    task: JSON | None = None
    seeds: JSON | None = None
    vlm: JSON | None = None
    embedder: str | None = None
    camera: JSON | None = None
    ablation: JSON | None = None
    robot: JSON | None = None
    provenance: JSON | None = None
    task_kind: str | None = None
    tasks: list[JSON] | None = None  # GOAT: the subgoal sequence (GoatTask entries)
    extra: dict[str, Any] = {}  # plain-string keys: recovered*, agent_pass*, ...

    JSON_FIELDS: ClassVar[tuple[str, ...]] = (
        "config", "house", "episode", "task", "seeds", "vlm", "camera", "robot", "provenance",
        "ablation", "tasks")
    # The shape each JSON field is checked against (the metadata keeps the decoded value: a
    # sim episode, a config, a house hold more than their shape names).
    SHAPES: ClassVar[dict[str, Any]] = {
        "config": FreeForm, "house": FreeForm | None, "episode": EpisodeSpec | None,
        "task": TaskSpec | None, "seeds": SeedsSpec | None, "vlm": VlmSpec | None,
        "camera": CameraSpec | None, "ablation": AblationSpec | None, "robot": FreeForm | None,
        "provenance": FreeForm | None, "tasks": list[FreeForm] | None}

    # -- building ---------------------------------------------------------------------------
    @classmethod
    def of(cls, *, source: str, config: Config, **fields_: Any) -> Metadata:
        """A new log's metadata: the toolkit's version and schema, the config and its digest."""
        from doraemon_replay import __version__
        from doraemon_replay.log.schema import SCHEMA_VERSION

        return cls(schema_version=SCHEMA_VERSION, toolkit_version=__version__, source=source,
                   config=config.to_dict(), config_hash=config.hash(), preset=config.preset,
                   **_as_json(fields_))

    def to_mcap(self) -> dict[str, str]:
        """The MCAP metadata: one JSON encoding (sorted keys, compact); None fields left out."""
        out: dict[str, str] = {}
        for f in _META_FIELDS:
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
        out = {f.name: getattr(self, f.name) for f in _META_FIELDS
               if getattr(self, f.name) is not None}
        return {**out, **self.extra}

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> Metadata:
        """Tolerant: a field of the wrong shape (an unvalidated, edited log) reads as absent."""
        kwargs: JSON = {}
        extra: JSON = {}
        for f in _META_FIELDS:
            if f.name not in data:
                continue
            value = data[f.name]
            if f.name in cls.JSON_FIELDS:
                want: type[Any] = list if f.name == "tasks" else dict
                kwargs[f.name] = value if isinstance(value, want) else None
            else:
                kwargs[f.name] = value if isinstance(value, str) else str(value)
        known = {f.name for f in _META_FIELDS}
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
        for f in _META_FIELDS:
            if f.name not in decoded or f.name not in Metadata.JSON_FIELDS:
                continue
            text = texts.get(f.name) if texts is not None else None
            if text is not None and (f.name, text) in _PASSED:
                continue
            found = _field_problem(f.name, decoded[f.name])
            if found is None:
                if text is not None:
                    _remember(_PASSED, (f.name, text), True)
            else:
                out.append(f"metadata {found}")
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

    def start_pose(self) -> Pose | None:
        """Where the episode (ObjectNav's, or a GOAT episode's first subgoal) started; None
        for a log that names no start (a robot's) or an edited one that names it wrongly."""
        start = (self.episode or {}).get("start")
        try:
            return Pose.from_dict(start) if isinstance(start, dict) else None
        except (KeyError, TypeError, ValueError):
            return None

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
        changes = _as_json(changes)
        known = {f.name for f in _META_FIELDS}
        extra = {**self.extra, **{k: v for k, v in changes.items() if k not in known}}
        return msgspec.structs.replace(
            self, **{k: v for k, v in changes.items() if k in known}, extra=extra)


def _as_json(fields_: Mapping[str, Any]) -> JSON:
    """The metadata fields with each typed value (a shape, a ``GoatTask``, a list of them) as
    the JSON the metadata holds."""
    def plain(v: Any) -> Any:
        if isinstance(v, Shape | Record):
            return v.to_json()
        if isinstance(v, list):
            return [plain(x) for x in v]
        return v

    return {k: plain(v) for k, v in fields_.items()}


def _int_or_none(value: Any) -> int | None:
    return int(value) if isinstance(value, int) and not isinstance(value, bool) else None


_META_FIELDS = tuple(f for f in msgspec.structs.fields(Metadata) if f.name != "extra")


def _field_problem(name: str, value: Any) -> str | None:
    """What is wrong with the metadata's decoded JSON field ``name`` (None when fine): every
    number finite, and the value of its shape (``Metadata.SHAPES``)."""
    found = finite_problem(value, name)
    if found:
        return found
    try:
        msgspec.convert(value, Metadata.SHAPES[name])
    except msgspec.ValidationError as exc:
        return worded(exc, name)
    if name == "tasks" and value is not None:
        for i, entry in enumerate(value):
            found = GoatTask.problem(entry, f"{name}[{i}]")
            if found:
                return found
    return None
