"""The step contract's output: a :class:`Decision` explains and replays one step.

Plain data that serialises to JSON losslessly: floats are written with
Python's shortest round-trip repr, infinities never appear (an infinite rho
is null with ``rho_infinite``), embeddings are float32 values written as
floats (exact).
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field, fields
from typing import Any

from doraemon_replay.types import Action


@dataclass
class Decision:
    step: int
    t_ns: int
    pose: dict[str, float]
    action: Action | None  # None in a perception-only pass (no action was decided)
    chosen: int | None
    candidates: list[dict[str, Any]]
    vlm: list[dict[str, Any]] = field(default_factory=list)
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
        d["vlm"] = [v["key"] for v in d["vlm"]]
        # Through JSON and back: tuples become lists, exactly as a reader sees the record.
        return json.loads(json.dumps(d, allow_nan=False))

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), sort_keys=True, allow_nan=False)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Decision:
        data = dict(d)
        data["action"] = Action.from_dict(d["action"]) if d.get("action") else None
        return cls(**data)
