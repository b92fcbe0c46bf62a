"""Input files of every verb: opened through one function that refuses, at once, what is not
a regular file.

Logs, bags and cache files are read with random access (an MCAP summary sits at the end), so
a named pipe, a ``<(...)`` process substitution, a device or a folder is no input: opening a
FIFO for reading would block until some writer appears, and a pipe cannot seek. Both
:func:`check_input` and :func:`open_input` refuse those with one :class:`InputError` line
(exit 3) naming the path; :func:`open_input` never blocks, even on a FIFO.
"""

from __future__ import annotations

import os
import stat
from pathlib import Path
from typing import BinaryIO

from doraemon_replay.errors import InputError


def _kind(mode: int) -> str | None:
    """What a non-regular file is, in words (None for a regular file)."""
    if stat.S_ISREG(mode):
        return None
    if stat.S_ISDIR(mode):
        return "a folder"
    if stat.S_ISFIFO(mode):
        return "a pipe (a FIFO or a <(...) substitution)"
    if stat.S_ISCHR(mode) or stat.S_ISBLK(mode):
        return "a device"
    if stat.S_ISSOCK(mode):
        return "a socket"
    return "not a regular file"


def refusal(path: str | Path, mode: int, *, folder_ok: bool = False) -> InputError | None:
    """The error for an input of file ``mode`` (None when it may be read)."""
    kind = _kind(mode)
    if kind is None or (folder_ok and stat.S_ISDIR(mode)):
        return None
    if stat.S_ISDIR(mode):
        return InputError(f"{path} is a folder; name a file")
    hint = ("inputs are read with random access: copy it to a file first"
            if stat.S_ISFIFO(mode) else "name a file")
    return InputError(f"{path} is {kind}, not a regular file; {hint}")


def check_input(path: str | Path, *, folder_ok: bool = False) -> Path:
    """``path`` if it is a regular file (or, with ``folder_ok``, a folder); it is not opened."""
    p = Path(path)
    try:
        st = os.stat(p)
    except FileNotFoundError:
        raise InputError(f"{p}: no such file") from None
    except (OSError, ValueError) as exc:
        raise InputError(f"{p}: cannot be read ({getattr(exc, 'strerror', None) or exc})") from None
    err = refusal(p, st.st_mode, folder_ok=folder_ok)
    if err is not None:
        raise err
    return p


def open_input(path: str | Path) -> BinaryIO:
    """Open the regular file ``path`` for binary reading; anything else is refused at once.

    The file is opened non-blocking (a FIFO then opens without waiting for a writer) and
    checked on the open descriptor, so what is read is what was checked.
    """
    p = Path(path)
    try:
        fd = os.open(p, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)
    except FileNotFoundError:
        raise InputError(f"{p}: no such file") from None
    except IsADirectoryError:
        raise InputError(f"{p} is a folder; name a file") from None
    except (OSError, ValueError) as exc:
        raise InputError(f"{p}: cannot be read ({getattr(exc, 'strerror', None) or exc})") from None
    try:
        err = refusal(p, os.fstat(fd).st_mode)
        if err is not None:
            raise err
        os.set_blocking(fd, True)
        return os.fdopen(fd, "rb")
    except BaseException:
        os.close(fd)
        raise
