"""Rewriting a log's records with valid CRCs, for tests that need malformed content."""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mcap.records import Channel, Message, Schema
from mcap.writer import CompressionType, IndexType, Writer

from doraemon_replay.log.doctor import _scan
from doraemon_replay.log.validate import RECORDS


@dataclass
class BaseLog:
    schemas: dict[int, Schema]
    channels: dict[int, Channel]
    messages: list[Message]
    metadata: dict[str, str]
    json_index: list[int]  # indexes of the messages on our JSON topics

    def topic(self, i: int) -> str:
        return self.channels[self.messages[i].channel_id].topic


def load(path: Path) -> BaseLog:
    scan = _scan(path)
    assert scan.metadata is not None and not scan.bad_chunks
    topic_of = {cid: ch.topic for cid, ch in scan.channels.items()}
    json_index = [i for i, m in enumerate(scan.messages) if topic_of[m.channel_id] in RECORDS]
    return BaseLog(scan.schemas, scan.channels, scan.messages, scan.metadata, json_index)


def write(base: BaseLog, target: Path, changed: dict[int, bytes],
          metadata: dict[str, str] | None = None) -> Path:
    """``base`` with the messages at the indexes of ``changed`` replaced, as a valid MCAP."""
    with target.open("wb") as fh:
        w = Writer(fh, compression=CompressionType.ZSTD, index_types=IndexType.ALL,
                   enable_crcs=True, enable_data_crcs=True)
        w.start(profile="", library="tests")
        w.add_metadata("doraemon.episode", metadata or base.metadata)
        sid = {i: w.register_schema(s.name, s.encoding, s.data) for i, s in base.schemas.items()}
        cid = {i: w.register_channel(c.topic, c.message_encoding, sid.get(c.schema_id, 0),
                                     dict(c.metadata)) for i, c in base.channels.items()}
        for i, m in enumerate(base.messages):
            w.add_message(cid[m.channel_id], log_time=m.log_time, publish_time=m.publish_time,
                          sequence=m.sequence, data=changed.get(i, m.data))
        w.finish()
    return target


def edit_first(base: BaseLog, target: Path, topic: str, edit: Callable[[Any], Any],
               nth: int = 0) -> Path:
    """Write ``base`` with the ``nth`` record of ``topic`` replaced by ``edit(record)``."""
    hits = [i for i in base.json_index if base.topic(i) == topic]
    i = hits[nth]
    new = edit(json.loads(base.messages[i].data))
    return write(base, target, {i: json.dumps(new, allow_nan=True).encode()})
