"""The episode log: one MCAP file per episode (format in ``docs/log-format.md``).

Layers as in mcap's own Python library: :mod:`~doraemon_replay.log.schema`
(topics, versions), :mod:`~doraemon_replay.log.records` (every record as a
typed msgspec Struct: its fields' rules, its JSON, its generated JSON Schema;
:func:`write_decision`), :mod:`~doraemon_replay.log.validate` (the checked decode),
:mod:`~doraemon_replay.log.writer` (ordered, flushed per step),
:mod:`~doraemon_replay.log.reader` (typed, streamed, checked),
:mod:`~doraemon_replay.log.doctor` (verdicts and recovery).
"""
