"""The episode log: one MCAP file per episode (format in ``docs/log-format.md``).

Layers as in mcap's own Python library: :mod:`~doraemon_replay.log.schema`
(topics, versions, JSON schemas), :mod:`~doraemon_replay.log.writer` (ordered,
flushed per step), :mod:`~doraemon_replay.log.reader` (typed, streamed,
checked), :mod:`~doraemon_replay.log.doctor` (verdicts and recovery).
"""
