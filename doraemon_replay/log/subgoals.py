"""Reading a GOAT log's subgoals: the sequence from the metadata, the per-subgoal records.

An ObjectNav log has no ``tasks``: it is one category subgoal.
"""

from __future__ import annotations

import json
from typing import Any

from doraemon_replay.log.reader import EpisodeLog
from doraemon_replay.log.schema import SUBGOAL


def log_tasks(log: EpisodeLog) -> list[dict[str, Any]]:
    """A GOAT log's subgoal sequence (metadata ``tasks``); empty for an ObjectNav log."""
    raw = log.metadata.get("tasks")
    if isinstance(raw, str):
        try:
            raw = json.loads(raw)
        except json.JSONDecodeError:
            return []
    return [t for t in raw if isinstance(t, dict)] if isinstance(raw, list) else []


def is_goat(log: EpisodeLog) -> bool:
    return log.metadata.get("task_kind") == "goat" and bool(log_tasks(log))


def subgoal_records(log: EpisodeLog) -> list[dict[str, Any]]:
    """The ``/doraemon/subgoal`` records by index (a crashed log lacks its last ones)."""
    return sorted((m.data for m in log.messages([SUBGOAL]) if isinstance(m.data, dict)),
                  key=lambda r: int(r.get("index", 0)))
