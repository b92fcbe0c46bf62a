"""The ``doraemon`` command: one thin module per verb (``doraemon_replay.cli.<verb>``)."""

from __future__ import annotations

import itertools
import sys
from pathlib import Path


def _is_the_program() -> bool:
    """Whether this process is the ``doraemon`` command (the console script, or ``python -m
    doraemon_replay.cli.main``), not a program or a test importing the CLI's modules."""
    argv = getattr(sys, "orig_argv", [])
    as_module = ("-m", "doraemon_replay.cli.main") in itertools.pairwise(argv)
    return as_module or Path(sys.argv[0] if sys.argv else "").name == "doraemon"


if _is_the_program():  # first of all: a Ctrl-C or SIGTERM from here on is exit 130, not 143
    from doraemon_replay.runtime import interrupts

    interrupts.hold()
