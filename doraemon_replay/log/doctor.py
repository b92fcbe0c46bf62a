"""Checking a log and salvaging a damaged one.

:func:`check` returns a verdict: ``healthy`` (exit 0), ``damaged`` (exit 1)
or ``foreign`` (exit 3, not a log of ours: random bytes, a ROS 2 bag). It
checks the summary and indexes, CRCs, the schema version, a step sequence
without gaps, that every image decodes and that the episode record exists.

:func:`recover` reads a damaged file record by record with the streaming
reader (which yields every whole record before the damage), keeps the steps
that were completed, and writes them to a new valid log marked
``recovered``; the input is never touched.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mcap.records import Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, IndexType, Writer

from doraemon_replay.errors import InputError
from doraemon_replay.log.errors import DamagedLog, LogError, NotOurLog
from doraemon_replay.log.reader import (
    READ_ERRORS,
    EpisodeLog,
    check_magic,
    image_pixels,
)
from doraemon_replay.log.schema import DEPTH, EPISODE, METADATA_NAME, RGB, SEGMENTATION, STEP
from doraemon_replay.log.writer import LIBRARY


@dataclass
class Verdict:
    path: Path
    status: str  # "healthy" | "damaged" | "foreign"
    problems: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    steps: int = 0

    @property
    def exit_code(self) -> int:
        return {"healthy": 0, "damaged": 1, "foreign": 3}[self.status]

    def lines(self) -> list[str]:
        head = {"healthy": "healthy", "damaged": "DAMAGED", "foreign": "NOT A LOG OF OURS"}
        out = [f"{self.path}: {head[self.status]} ({self.steps} steps)"]
        out += [f"  problem: {p}" for p in self.problems]
        out += [f"  note: {n}" for n in self.notes]
        return out


def check(path: str | Path) -> Verdict:
    path = Path(path)
    try:
        log = EpisodeLog(path)
    except NotOurLog as exc:
        return Verdict(path, "foreign", [str(exc)])
    except DamagedLog as exc:
        return Verdict(path, "damaged", [str(exc)])
    except LogError as exc:  # a newer schema: not damage, and not ours to read
        return Verdict(path, "foreign", [str(exc)])
    v = Verdict(path, "healthy")
    with log:
        if log.recovered:
            lacks = log.metadata.get("recovered_lacks", "")
            v.notes.append(f"recovered from {log.metadata.get('recovered_from', '?')}"
                           + (f"; lacks: {lacks}" if lacks else ""))
        expected = 0
        images = 0
        episode = None
        try:
            for m in log.messages():
                if m.topic == STEP:
                    if int(m.data["step"]) != expected:
                        v.problems.append(f"step sequence jumps from {expected - 1} to "
                                          f"{m.data['step']}")
                    expected = int(m.data["step"]) + 1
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
        except DamagedLog as exc:
            v.problems.append(str(exc))
        if episode is None and not log.recovered:
            v.problems.append("no episode record (/doraemon/episode): the recorder did not finish")
        v.notes.append(f"{images} images decoded; schema {log.metadata.get('schema_version')}; "
                       f"source {log.source}")
    if v.problems:
        v.status = "damaged"
    return v


def recover(path: str | Path, out: str | Path) -> tuple[int, list[str]]:
    """Salvage the completed steps of ``path`` into a new log ``out``; (steps, what it lacks)."""
    path, out = Path(path), Path(out)
    if out.resolve() == path.resolve():
        raise InputError(f"{out}: --recover must name a new file, never the input")
    if out.exists():
        raise InputError(f"{out} exists; choose a new file name (nothing is overwritten)")
    check_magic(path)
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    messages: list[Message] = []
    metadata: dict[str, str] | None = None
    with path.open("rb") as fh:
        try:
            for record in StreamReader(fh, validate_crcs=True).records:
                if isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Channel):
                    channels[record.id] = record
                elif isinstance(record, Message):
                    messages.append(record)
                elif isinstance(record, Metadata) and record.name == METADATA_NAME:
                    metadata = dict(record.metadata)
        except READ_ERRORS:
            pass  # everything whole before the damage has been read
    if metadata is None:
        raise NotOurLog(f"{path}: no doraemon.episode metadata survives: nothing to recover")
    topic_of = {cid: ch.topic for cid, ch in channels.items()}
    step_times = [m.log_time for m in messages if topic_of.get(m.channel_id) == STEP]
    has_episode = any(topic_of.get(m.channel_id) == EPISODE for m in messages)
    last = max(step_times) if step_times else -1
    # A step is complete once its step record is written; drop the unfinished one after it.
    keep = [m for m in messages if has_episode or m.log_time <= last
            or (topic_of.get(m.channel_id) not in {STEP, RGB, DEPTH, SEGMENTATION}
            and m.log_time <= max(last, 0))]
    lacks = [] if has_episode else ["episode record"]
    meta = dict(metadata)
    meta.update({"recovered": "true", "recovered_from": path.name,
                 "recovered_lacks": ", ".join(lacks), "recovered_steps": str(len(step_times))})
    with out.open("xb") as fh:
        w = Writer(fh, compression=CompressionType.ZSTD, index_types=IndexType.ALL,
                   enable_crcs=True, enable_data_crcs=True)
        w.start(profile="", library=LIBRARY)
        w.add_metadata(METADATA_NAME, dict(sorted(meta.items())))
        sid_map = {sid: w.register_schema(s.name, s.encoding, s.data)
                   for sid, s in sorted(schemas.items())}
        cid_map = {cid: w.register_channel(ch.topic, ch.message_encoding,
                                           sid_map.get(ch.schema_id, 0), dict(ch.metadata))
                   for cid, ch in sorted(channels.items())}
        for m in keep:
            if m.channel_id in cid_map:
                w.add_message(cid_map[m.channel_id], log_time=m.log_time, data=m.data,
                              publish_time=m.publish_time, sequence=m.sequence)
        w.finish()
    return len(step_times), lacks


def verdict_json(v: Verdict) -> dict[str, Any]:
    return {"path": str(v.path), "status": v.status, "steps": v.steps, "problems": v.problems,
            "notes": v.notes}


def dumps(v: Verdict) -> str:
    return json.dumps(verdict_json(v), sort_keys=True)
