"""Reading a GOAT log's subgoals: the sequence from the metadata, the per-subgoal records.

An ObjectNav log has no ``tasks``: it is one category subgoal.
"""

from __future__ import annotations

from typing import Any

from doraemon_replay.log.reader import EpisodeLog


def log_tasks(log: EpisodeLog) -> list[dict[str, Any]]:
    """A GOAT log's subgoal sequence (metadata ``tasks``); empty for an ObjectNav log."""
    return log.goat_tasks


def is_goat(log: EpisodeLog) -> bool:
    return log.is_goat


def subgoal_records(log: EpisodeLog) -> list[dict[str, Any]]:
    """The ``/doraemon/subgoal`` records by index (a crashed log lacks its last ones)."""
    return [rec.to_json() for rec in log.subgoal_records()]
