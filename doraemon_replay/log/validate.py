"""Checking every JSON record of a log as it is read: types, finiteness, ranges.

The reader calls :func:`check_record` on each record of our JSON topics and
:func:`check_metadata` on the ``doraemon.episode`` metadata, so nothing past
the reader (replay, eval, view, sweep, resim, cache) ever sees a NaN pose, a
step record that is a list, a step number of 2**70 or an embedding that does
not decode. A bad record is a :class:`BadRecord` (an input error, exit 3)
naming the log, the topic, the step and the field; ``doraemon doctor`` runs the
same checks and lists every bad record.

The rules are the record dataclasses' own (:mod:`doraemon_replay.log.records`):
the JSON Schema a new log carries is generated from the same fields.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

from doraemon_replay.log.errors import LogError
from doraemon_replay.log.records import RECORD_TYPES, Metadata, Record
from doraemon_replay.log.rules import MAX_STEP, Rule

if TYPE_CHECKING:
    from doraemon_replay.config import Config

RECORDS: dict[str, Rule] = {topic: t.rule() for topic, t in RECORD_TYPES.items()}
# The fast path of each topic whose record checks nothing past its rule (an embedding's
# checks its data's length too): a record it accepts is fine with no further call.
_FAST: dict[str, Any] = {topic: RECORDS[topic].ok for topic, t in RECORD_TYPES.items()
                         if t.problem.__func__ is Record.problem.__func__}  # type: ignore[attr-defined]


class BadRecord(LogError):
    """A record whose CRC is valid but whose content is malformed (exit 3)."""


def problem(topic: str, data: Any) -> str | None:
    """What is wrong with ``data`` as a record of ``topic`` (None when it is fine)."""
    kind = RECORD_TYPES.get(topic)
    return None if kind is None else kind.problem(data)


def where(topic: str, data: Any, log_time: int) -> str:
    """``topic at step N`` when the record names a sane step, else its time."""
    step = data.get("step") if isinstance(data, dict) else None
    if isinstance(step, int) and not isinstance(step, bool) and 0 <= step <= MAX_STEP:
        return f"{topic} at step {step}"
    return f"{topic} at t={log_time} ns"


def check_record(path: Path, topic: str, data: Any, log_time: int) -> None:
    """Raise :class:`BadRecord` if ``data`` is not a valid record of ``topic``."""
    fast = _FAST.get(topic)
    if fast is not None:
        try:
            if fast(data):
                return
        except RecursionError:  # too deep for the fast path: the check below words it
            pass
    what = problem(topic, data)
    if what is not None:
        raise BadRecord(f"{path}: bad record on {where(topic, data, log_time)}: {what}; the log "
                        "is damaged or was edited: 'doraemon doctor' lists every bad record")


def metadata_problems(metadata: Mapping[str, Any]) -> list[str]:
    """What is wrong with the decoded ``doraemon.episode`` metadata (empty when fine)."""
    return Metadata.problems(metadata)


def check_metadata(path: Path, metadata: Mapping[str, Any],
                   texts: Mapping[str, str] | None = None) -> Config | None:
    """Raise :class:`BadRecord` naming the first problem of the log's metadata; else the
    agent config it holds (built by the check; None when it holds none). ``texts``: the
    MCAP strings it was decoded from (see :meth:`Metadata.checked`)."""
    problems, config = Metadata.checked(metadata, texts)
    if problems:
        raise BadRecord(f"{path}: bad {problems[0]}; the log is damaged or was edited: "
                        "'doraemon doctor' lists every bad record")
    return config
