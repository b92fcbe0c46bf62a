"""Reading a GOAT log's subgoals: the sequence from the metadata, the per-subgoal records.

An ObjectNav log has no ``tasks``: it is one category subgoal. Both come typed
(:class:`~doraemon_replay.log.records.GoatTask`,
:class:`~doraemon_replay.log.records.SubgoalRecord`), as the reader's accessors give them.
"""

from __future__ import annotations

from doraemon_replay.log.reader import EpisodeLog
from doraemon_replay.log.records import GoatTask, SubgoalRecord


def log_tasks(log: EpisodeLog) -> list[GoatTask]:
    """A GOAT log's subgoal sequence (metadata ``tasks``); empty for an ObjectNav log."""
    return log.goat_tasks


def is_goat(log: EpisodeLog) -> bool:
    return log.is_goat


def subgoal_records(log: EpisodeLog) -> list[SubgoalRecord]:
    """The ``/doraemon/subgoal`` records by index (a crashed log lacks its last ones)."""
    return log.subgoal_records()
