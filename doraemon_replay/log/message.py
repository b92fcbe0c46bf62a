"""One message as a reader hands it on: its topic, log time, schema and record."""

from __future__ import annotations

from typing import Any

from doraemon_replay.log.records import Record


class Message:
    """One message as read: ``record`` the typed record of a JSON record topic (None for
    any other); ``data`` a dict for JSON channels (a record's, made from it when first
    asked for), a protobuf message otherwise (undecoded: a memoryview)."""

    __slots__ = ("_data", "log_time", "record", "schema", "topic")

    def __init__(self, topic: str, log_time: int, schema: str, data: Any,
                 record: Record | None = None) -> None:
        self.topic, self.log_time, self.schema = topic, log_time, schema
        self._data, self.record = data, record

    @property
    def data(self) -> Any:
        if self._data is None and self.record is not None:
            self._data = self.record.to_json()
        return self._data

    def __repr__(self) -> str:
        return f"Message({self.topic!r}, {self.log_time}, {self.schema!r})"
