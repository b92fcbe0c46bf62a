"""Checking every JSON record of a log as it is read: types, finiteness, ranges.

The reader decodes each record of our JSON topics with :func:`decode_record`,
straight into its typed record (:mod:`doraemon_replay.log.records`, msgspec
``Struct`` s whose fields carry the rules), and checks the ``doraemon.episode``
metadata with :func:`check_metadata`, so nothing past the reader (replay, eval,
view, sweep, resim, cache) ever sees a NaN pose, a step record that is a list, a
step number of 2**70 or an embedding that does not decode. A bad record is a
:class:`BadRecord` (an input error, exit 3) naming the log, the topic, the step
and the field (``$.pose.x``); ``doraemon doctor`` runs the same checks and lists
every bad record.

The JSON Schema a new log carries is generated from the same types.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import msgspec

from doraemon_replay.log.errors import LogError
from doraemon_replay.log.records import (
    MAX_STEP,
    RECORD_TYPES,
    Metadata,
    Record,
    decode,
    finite_problem,
    worded,
)

if TYPE_CHECKING:
    from doraemon_replay.config import Config

RECORDS: frozenset[str] = frozenset(RECORD_TYPES)  # the topics whose records are checked
DAMAGED = "; the log is damaged or was edited: 'doraemon doctor' lists every bad record"


class BadRecord(LogError):
    """A record whose CRC is valid but whose content is malformed (exit 3)."""


def problem(topic: str, data: Any) -> str | None:
    """What is wrong with decoded JSON ``data`` as a record of ``topic`` (None when fine)."""
    kind = RECORD_TYPES.get(topic)
    return None if kind is None else kind.problem(data)


def where(topic: str, data: Any, log_time: int) -> str:
    """``topic at step N`` when the record names a sane step, else its time."""
    step = data.get("step") if isinstance(data, dict) else getattr(data, "step", None)
    if isinstance(step, int) and not isinstance(step, bool) and 0 <= step <= MAX_STEP:
        return f"{topic} at step {step}"
    return f"{topic} at t={log_time} ns"


def check_record(path: Path, topic: str, data: Any, log_time: int) -> None:
    """Raise :class:`BadRecord` if decoded JSON ``data`` is not a valid record of ``topic``."""
    what = problem(topic, data)
    if what is not None:
        raise BadRecord(f"{path}: bad record on {where(topic, data, log_time)}: {what}{DAMAGED}")


def not_json(path: Path, topic: str, log_time: int, why: str) -> BadRecord:
    return BadRecord(f"{path}: bad record on {topic} at t={log_time} ns: not JSON ({why})"
                     + DAMAGED)


def loads(path: Path, topic: str, data: bytes | memoryview, log_time: int) -> Any:
    """JSON text decoded as it is (no type: a record of another topic, a record doctor
    looks at); text that is not strict JSON is a :class:`BadRecord`, as :func:`decode_record`
    words it (a NaN names its field)."""
    data = _plain(data)
    try:
        return msgspec.json.decode(data)
    except msgspec.DecodeError as exc:
        raise _malformed(path, topic, data, log_time, exc) from None
    except RecursionError:
        raise not_json(path, topic, log_time, "nested too deep") from None


def decode_record(path: Path, topic: str, data: bytes | memoryview, log_time: int) -> Record:
    """The typed record of ``topic`` in ``data``, checked by its type as it is decoded (in
    C); a record that breaks a rule, or is not strict JSON, is a :class:`BadRecord`."""
    data = _plain(data)
    try:
        return decode(topic, data)
    except msgspec.ValidationError as exc:
        try:
            raw = msgspec.json.decode(data)  # only for the step it names
        except (msgspec.DecodeError, RecursionError):
            raw = None
        raise BadRecord(f"{path}: bad record on {where(topic, raw, log_time)}: "
                        f"{worded(exc)}{DAMAGED}") from None
    except msgspec.DecodeError as exc:
        raise _malformed(path, topic, data, log_time, exc) from None
    except RecursionError:
        raise not_json(path, topic, log_time, "nested too deep") from None


def _plain(data: bytes | memoryview) -> bytes | memoryview:
    """``data`` as one run of bytes: the reader's views of a chunk are; any other view (cast,
    strided) is copied, as its bytes are what the record is."""
    if type(data) is memoryview and not (data.c_contiguous and data.ndim == 1
                                         and data.itemsize == 1):
        return data.tobytes()
    return data


def _malformed(path: Path, topic: str, data: bytes | memoryview, log_time: int,
               exc: msgspec.DecodeError) -> BadRecord:
    """The error of text msgspec refuses as JSON: where the standard library reads it (a
    NaN, an Infinity: JSON that Python writes), the field holding the number that is not
    finite; else what msgspec says is wrong with the text."""
    try:
        value = json.loads(bytes(data))
    except (ValueError, RecursionError):
        return not_json(path, topic, log_time, str(exc))
    found = finite_problem(value, "$")
    if found is None:
        return not_json(path, topic, log_time, str(exc))
    return BadRecord(f"{path}: bad record on {where(topic, value, log_time)}: {found}{DAMAGED}")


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
        raise BadRecord(f"{path}: bad {problems[0]}{DAMAGED}")
    return config
