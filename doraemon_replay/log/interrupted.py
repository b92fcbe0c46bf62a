"""Interrupted episodes: kept, recognisable by name, and never mistaken for finished ones.

An episode stopped before its end (Ctrl-C, SIGTERM) is still a whole log,
marked ``interrupted`` in its episode record, but it is not the episode the
record command was asked for. So the recorder publishes it as
``NAME.interrupted.mcap`` (``NAME.interrupted-2.mcap``, ... when one is there
already: none is replaced), beside where ``NAME.mcap`` belongs, and a re-run
of the same command records ``NAME.mcap`` again. A log an older toolkit
published as ``NAME.mcap`` is recognised by its own episode record and moved
to the same kind of name before the episode is recorded again. Nothing is
deleted: a complete log is never touched, and every interrupted one is kept.
"""

from __future__ import annotations

import os
from pathlib import Path

from doraemon_replay.errors import InputError
from doraemon_replay.files.outputs import output_error
from doraemon_replay.log.errors import LogError
from doraemon_replay.log.schema import EPISODE

MARK = ".interrupted"
MAX_KEPT = 1000  # interrupted copies of one episode: past this, a loop, not a user


def candidates(final: Path) -> list[Path]:
    """The names an interrupted ``final`` may take, in order."""
    stem, suffix = final.name.removesuffix(final.suffix), final.suffix
    return [final.with_name(f"{stem}{MARK}{'' if n == 1 else f'-{n}'}{suffix}")
            for n in range(1, MAX_KEPT + 1)]


def free_name(final: Path) -> Path:
    """The first interrupted name for ``final`` that no file holds."""
    for path in candidates(final):
        if not os.path.lexists(path):
            return path
    raise InputError(f"{final}: {MAX_KEPT} interrupted copies of this episode exist; move "
                     "them away")


def is_interrupted_log(path: Path) -> bool:
    """Whether ``path`` is one of our logs whose episode record says it was interrupted (a
    log that does not read, or reads as finished, is not)."""
    from doraemon_replay.log.reader import EpisodeLog

    try:
        with EpisodeLog(path, validate=False) as log:
            episode = None
            for m in log.messages([EPISODE]):  # unchecked: the last one, as decoded
                episode = m.data
    except LogError:
        return False
    return isinstance(episode, dict) and episode.get("interrupted") is True


def move_aside(path: Path) -> Path:
    """Rename the interrupted log ``path`` to its first free interrupted name, never over a
    file (a hard link, then the old name removed); returns the new name."""
    for target in candidates(path):
        try:
            os.link(path, target)
        except FileExistsError:
            continue
        except OSError as exc:
            raise output_error(target, exc) from None
        try:
            os.unlink(path)
        except OSError as exc:
            raise output_error(path, exc) from None
        return target
    raise InputError(f"{path}: {MAX_KEPT} interrupted copies of this episode exist; move "
                     "them away")
