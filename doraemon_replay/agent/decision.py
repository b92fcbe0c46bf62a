"""The step contract's output, :class:`Decision`: a core record type (it lives in
:mod:`doraemon_replay.types`, so the log never imports the agent); re-exported here for the
agent's own modules."""

from __future__ import annotations

from doraemon_replay.types import Decision

__all__ = ["Decision"]
