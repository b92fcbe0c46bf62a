"""The ``doraemon`` command: one thin module per verb (``doraemon_replay.cli.<verb>``)."""
