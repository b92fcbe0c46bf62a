"""Checking a log and salvaging a damaged one.

:func:`check` returns a verdict: ``healthy`` (exit 0), ``damaged`` (exit 1),
``interrupted`` (exit 1: a whole log of an episode stopped before its end),
``foreign`` (exit 3, not a log of ours: random bytes, a ROS 2 bag) or
``unreadable`` (exit 3, a schema version this toolkit cannot read). It
checks the summary and indexes, CRCs, the schema version, every JSON record
and the metadata against the same rules the reader applies
(:mod:`doraemon_replay.log.validate`, every bad record listed), a step
sequence without gaps, that every image decodes and that the episode record
exists. A chunk that fails is passed and named with the topics it held, so
damage to optional topics only (the viewer's ``/scene``, ``/log``) is said to
be that. A log that does not open is counted as far as ``--recover`` could
salvage it.

:func:`recover` reads a damaged file record by record, skipping any chunk that
fails its CRC or does not decompress, any JSON record that fails validation,
any message that does not parse and any metadata field that fails its rule,
keeps every completed step before and after them, and writes them to a new
log marked ``recovered``; the input is never touched. The new log is checked
before it is published: only a log this doctor accepts is ever written.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mcap.records import Channel, Chunk, Message, Metadata, Schema
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.writer import CompressionType, IndexType, Writer

from doraemon_replay.errors import InputError
from doraemon_replay.files.outputs import atomic_output, check_output
from doraemon_replay.log.errors import DamagedLog, LogError, NotOurLog
from doraemon_replay.log.reader import (
    READ_ERRORS,
    DamagedChunk,
    EpisodeLog,
    _proto,
    check_magic,
    check_version,
    image_pixels,
    json_record,
    open_log_file,
)
from doraemon_replay.log.schema import (
    DEPTH,
    EPISODE,
    LOG,
    METADATA_NAME,
    RGB,
    SCENE,
    SEGMENTATION,
    STEP,
    TIMING,
)
from doraemon_replay.log.validate import RECORDS, BadRecord, metadata_problems, problem, where
from doraemon_replay.log.writer import LIBRARY


@dataclass
class Verdict:
    path: Path
    # "healthy" | "damaged" | "interrupted" (whole, but the episode stopped before its end)
    # | "foreign" | "unreadable" (a schema this toolkit cannot read)
    status: str
    problems: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    steps: int = 0

    @property
    def exit_code(self) -> int:
        return {"healthy": 0, "damaged": 1, "interrupted": 1, "foreign": 3,
                "unreadable": 3}[self.status]

    def lines(self) -> list[str]:
        head = {"healthy": "healthy", "damaged": "DAMAGED", "interrupted": "INTERRUPTED",
                "foreign": "NOT A LOG OF OURS",
                "unreadable": "CANNOT BE READ (schema version)"}
        out = [f"{self.path}: {head[self.status]} ({self.steps} steps)"]
        out += [f"  problem: {p}" for p in self.problems]
        out += [f"  note: {n}" for n in self.notes]
        return out


def check(path: str | Path) -> Verdict:
    path = Path(path)
    try:
        log = EpisodeLog(path, validate=False)
    except NotOurLog as exc:
        return Verdict(path, "foreign", [str(exc)])
    except DamagedLog as exc:
        return _damaged_verdict(path, exc)
    except LogError as exc:  # a newer or unknown schema: not damage, and not ours to read
        return Verdict(path, "unreadable", [str(exc)])
    v = Verdict(path, "healthy")
    with log:
        if log.recovered:
            lacks = log.meta.note("recovered_lacks")
            v.notes.append(f"recovered from {log.meta.note('recovered_from', '?')}"
                           + (f"; lacks: {lacks}" if lacks else ""))
        v.problems += [f"bad {p}" for p in metadata_problems(log.metadata)]
        expected = 0
        images = 0
        episode = None
        damaged: list[DamagedChunk] = []
        interrupted = False
        try:
            for m in log.messages(damaged=damaged):
                if m.topic in RECORDS:
                    what = problem(m.topic, m.data)
                    if what is not None:
                        v.problems.append(f"bad record on {where(m.topic, m.data, m.log_time)}: "
                                          f"{what}")
                        continue
                if m.topic == STEP:
                    step = int(m.data["step"])
                    if step != expected:
                        jump = f"step sequence jumps from {expected - 1} to {step}"
                        (v.notes if log.recovered else v.problems).append(jump)
                    expected = step + 1
                    v.steps += 1
                elif m.topic in (RGB, DEPTH, SEGMENTATION):
                    try:
                        image_pixels(m.data, rgb=m.topic == RGB)
                        images += 1
                    except ValueError:
                        v.problems.append(f"an image on {m.topic} at t={m.log_time} ns does "
                                          "not decode")
                elif m.topic == EPISODE:
                    episode = m.data
        except BadRecord as exc:  # a record that is not JSON ends what can be read
            v.problems.append(str(exc))
        except DamagedLog as exc:
            v.problems.append(str(exc))
        lost = sorted({t for c in damaged for t in c.topics})
        if damaged:
            v.problems.append(_chunk_damage(damaged, lost))
        if episode is None and not log.recovered:
            if damaged and (EPISODE in lost or not all(c.topics for c in damaged)):
                v.problems.append("no episode record (/doraemon/episode): it is in a damaged "
                                  "chunk")
            else:
                v.problems.append("no episode record (/doraemon/episode): the recorder did not "
                                  "finish")
        elif isinstance(episode, dict) and episode.get("interrupted") is True:
            interrupted = True
            v.notes.append("the episode was interrupted before its end (Ctrl-C or a stop): "
                           "eval leaves it out unless --include-interrupted; record it again "
                           "(a re-run of the record command does)")
        v.notes.append(f"{images} images decoded; schema {log.meta.schema_version}; "
                       f"source {log.source}")
    if v.problems:
        v.status = "damaged"
    elif interrupted:
        v.status = "interrupted"
    return v


# Topics that no verb's result depends on: the viewer's scene, log lines, wall-clock timings.
OPTIONAL_TOPICS = frozenset({SCENE, LOG, TIMING})


def _chunk_damage(damaged: list[DamagedChunk], lost: list[str]) -> str:
    """One problem line for the chunks that fail: what they held, and what that means."""
    n = len(damaged)
    head = f"{n} chunk(s) fail their CRC or do not decompress"
    if all(c.topics for c in damaged) and set(lost) <= OPTIONAL_TOPICS:
        return (f"{head}, holding only optional topics ({', '.join(lost)}): every step and the "
                "episode record are intact, so replay and eval read the log; the viewer lacks "
                f"what they held ('doraemon doctor LOG --recover OUT.mcap' writes a log "
                "without them)")
    what = ", ".join(lost) if all(c.topics for c in damaged) else "topics the index does not name"
    return f"{head}, holding {what} (first: {damaged[0].error})"


def _damaged_verdict(path: Path, exc: DamagedLog) -> Verdict:
    """A log that does not open: say how many steps ``--recover`` would salvage."""
    v = Verdict(path, "damaged", [str(exc)])
    try:
        scan = _scan(path)
    except LogError:
        return v
    if scan.metadata is None:
        v.notes.append("no doraemon.episode metadata survives: nothing to recover")
        return v
    topic_of = {cid: ch.topic for cid, ch in scan.channels.items()}
    v.steps = sum(1 for m in scan.messages if topic_of.get(m.channel_id) == STEP)
    if scan.bad_chunks:
        v.problems.append(f"{scan.bad_chunks} chunk(s) fail their CRC or do not decompress")
    v.notes.append(f"{v.steps} steps can be salvaged: doraemon doctor {path} --recover OUT.mcap")
    return v


@dataclass
class _Scan:
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    messages: list[Message] = field(default_factory=list)
    metadata: dict[str, str] | None = None
    bad_chunks: int = 0
    bad_records: list[str] = field(default_factory=list)


def _scan(path: Path) -> _Scan:
    """Every whole record of ``path`` in file order; a chunk that fails its CRC or does not
    decompress is skipped (and counted) and reading goes on after it."""
    check_magic(path)
    scan = _Scan()

    def take(record: Any) -> None:
        if isinstance(record, Schema):
            scan.schemas[record.id] = record
        elif isinstance(record, Channel):
            scan.channels[record.id] = record
        elif isinstance(record, Message):
            scan.messages.append(record)
        elif isinstance(record, Metadata) and record.name == METADATA_NAME:
            scan.metadata = dict(record.metadata)

    with open_log_file(path) as fh:
        try:
            for record in StreamReader(fh, emit_chunks=True, validate_crcs=False).records:
                if isinstance(record, Chunk):
                    try:
                        inner = breakup_chunk(record, validate_crc=True)
                    except READ_ERRORS:
                        scan.bad_chunks += 1
                        continue
                    for r in inner:
                        take(r)
                else:
                    take(record)
        except READ_ERRORS:
            pass  # everything whole before the truncation has been read
    return scan


def recover(path: str | Path, out: str | Path, *, force: bool = False) -> tuple[int, list[str]]:
    """Salvage the completed steps of ``path`` into a new log ``out``; (steps, what it lacks).

    Chunks that fail their CRC and JSON records that fail validation are
    skipped; every intact step before and after them is kept.
    """
    path, out = Path(path), Path(out)
    # Staged under a name that is no input: `doctor X.mcap.partial --recover X.mcap` works.
    check_output(out, force=force, inputs=[path], flag="--recover", atomic=True)
    scan = _scan(path)
    if scan.metadata is None:
        raise NotOurLog(f"{path}: no doraemon.episode metadata survives: nothing to recover")
    check_version(path, scan.metadata)  # a log this toolkit cannot read is not its to salvage
    topic_of = {cid: ch.topic for cid, ch in scan.channels.items()}
    messages, bad = _valid_messages(path, scan, topic_of)
    step_times = [m.log_time for m in messages if topic_of.get(m.channel_id) == STEP]
    has_episode = any(topic_of.get(m.channel_id) == EPISODE for m in messages)
    last = max(step_times) if step_times else -1
    # A step is complete once its step record is written; drop the unfinished one after it.
    keep = [m for m in messages if has_episode or m.log_time <= last
            or (topic_of.get(m.channel_id) not in {STEP, RGB, DEPTH, SEGMENTATION}
            and m.log_time <= max(last, 0))]
    lacks = [] if has_episode else ["episode record"]
    if scan.bad_chunks:
        lacks.append(f"{scan.bad_chunks} damaged chunk(s)")
    if bad:
        lacks.append(f"{bad} bad record(s)")
    meta, dropped = _sound_metadata(scan.metadata)
    lacks += [f"metadata {name} (damaged)" for name in dropped]
    meta.update({"recovered": "true", "recovered_from": path.name,
                 "recovered_lacks": ", ".join(lacks), "recovered_steps": str(len(step_times))})
    with atomic_output(out, force=force, inputs=[path], flag="--recover") as part:
        with part.open("wb") as fh:
            w = Writer(fh, compression=CompressionType.ZSTD, index_types=IndexType.ALL,
                       enable_crcs=True, enable_data_crcs=True)
            w.start(profile="", library=LIBRARY)
            w.add_metadata(METADATA_NAME, dict(sorted(meta.items())))
            sid_map = {sid: w.register_schema(s.name, s.encoding, s.data)
                       for sid, s in sorted(scan.schemas.items())}
            cid_map = {cid: w.register_channel(ch.topic, ch.message_encoding,
                                               sid_map.get(ch.schema_id, 0), dict(ch.metadata))
                       for cid, ch in sorted(scan.channels.items())}
            for m in keep:
                if m.channel_id in cid_map:
                    w.add_message(cid_map[m.channel_id], log_time=m.log_time, data=m.data,
                                  publish_time=m.publish_time, sequence=m.sequence)
            w.finish()  # type: ignore[no-untyped-call]
        # Only a log this doctor accepts is published: what it still finds is said, and
        # nothing is written (the staging file goes with the error).
        verdict = check(part)
        if verdict.status not in ("healthy", "interrupted"):
            raise InputError(f"{path}: nothing recoverable was written: the salvaged log would "
                             f"still be {verdict.status} ({'; '.join(verdict.problems)[:300]})")
    return len(step_times), lacks


def _sound_metadata(raw: dict[str, str]) -> tuple[dict[str, str], list[str]]:
    """The metadata strings without the JSON fields that fail their rules (damaged bytes);
    and the names of those left out."""
    from doraemon_replay.log.records import Metadata as Meta

    decoded = Meta.decode(raw)
    dropped = [name for name in Meta.JSON_FIELDS
               if name in decoded and Meta.problems({name: decoded[name]})]
    return {k: v for k, v in raw.items() if k not in dropped}, dropped


def _valid_messages(path: Path, scan: _Scan,
                    topic_of: dict[int, str]) -> tuple[list[Message], int]:
    """The scanned messages without the JSON records that fail validation (and their count)."""
    kept: list[Message] = []
    bad = 0
    schema_of = {cid: scan.schemas[ch.schema_id].name for cid, ch in scan.channels.items()
                 if ch.schema_id in scan.schemas}
    for m in scan.messages:
        topic = topic_of.get(m.channel_id)
        if topic not in RECORDS and m.channel_id in schema_of:
            # A protobuf message whose bytes do not parse (or an image that does not decode)
            # would end every reader's pass over the salvaged log.
            try:
                msg = _proto(schema_of[m.channel_id], m.data)
                if topic in (RGB, DEPTH, SEGMENTATION):
                    image_pixels(msg, rgb=topic == RGB)
            except READ_ERRORS:  # ValueError among them (an image that does not decode)
                bad += 1
                continue
        if topic in RECORDS:
            try:
                data = json_record(path, topic, m.data, m.log_time)
            except BadRecord:
                bad += 1
                continue
            if problem(topic, data) is not None:
                bad += 1
                continue
        kept.append(m)
    return kept, bad


def verdict_json(v: Verdict) -> dict[str, Any]:
    return {"path": str(v.path), "status": v.status, "steps": v.steps, "problems": v.problems,
            "notes": v.notes}


def dumps(v: Verdict) -> str:
    return json.dumps(verdict_json(v), sort_keys=True)
