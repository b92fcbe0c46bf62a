"""Errors about log files; each message names the file and what to do."""

from __future__ import annotations

from doraemon_replay.errors import InputError


class LogError(InputError):
    """A file that cannot be read as a doraemon-replay log (exit 3)."""


class NotOurLog(LogError):
    """Random bytes, an empty file, or an MCAP written by another tool (a ROS 2 bag)."""


class NewerSchema(LogError):
    """A log of a schema major version this toolkit does not read."""


class UnknownSchema(LogError):
    """A log whose ``schema_version`` is not ``MAJOR.MINOR`` or names no version we wrote."""


class DamagedLog(LogError):
    """A truncated or corrupted log; ``doraemon doctor LOG --recover OUT`` salvages it."""
