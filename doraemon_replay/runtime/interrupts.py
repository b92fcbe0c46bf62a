"""Ctrl-C and SIGTERM as one KeyboardInterrupt, from a process's first line to its last.

- :func:`hold` (the CLI package's first act) and :func:`install` (``main``'s) put the
  handlers in place before anything heavy is imported, so a signal in a verb's first
  moments is "interrupted" (exit 130) like any other;
- :func:`raise_interrupt` never raises inside ctypes' argument conversion: a
  KeyboardInterrupt raised there comes out as ``ctypes.ArgumentError("argument 1:
  KeyboardInterrupt: ")``, which no ``except KeyboardInterrupt`` sees (PyOpenGL's EGL
  handles convert in Python, in every ``eglMakeCurrent`` of a MuJoCo render); nor inside
  an import (see :func:`in_import`): the signal comes again a moment later;
- :func:`is_interrupt` recognises an interrupt that a wrapper got hold of anyway.
"""

from __future__ import annotations

import os
import re
import signal
import threading
from types import FrameType
from typing import Any

# Modules whose Python code runs inside a ctypes call (argument converters, callbacks).
_CTYPES_MODULES = ("ctypes", "OpenGL")
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)
RETRY_S = 0.01  # how soon a deferred signal is delivered again
_WRAPPED = re.compile(r"argument \d+: KeyboardInterrupt\b")


def in_ctypes_call(frame: FrameType | None) -> bool:
    """Whether ``frame`` (where a signal handler interrupted) is ctypes' or PyOpenGL's code."""
    name = frame.f_globals.get("__name__", "") if frame is not None else ""
    return any(name == m or name.startswith(m + ".") for m in _CTYPES_MODULES)


def in_import(frame: FrameType | None) -> bool:
    """Whether ``frame`` runs inside an ``import``. An interrupt raised there leaves a module
    half made, and when a C extension's own Python code (``PyRun_String``) is what it
    interrupts, CPython notes an "unhandled" KeyboardInterrupt that no ``except`` clears:
    the process then kills itself with SIGINT at exit, whatever exit code ``main`` returned."""
    while frame is not None:
        if frame.f_code.co_filename.startswith("<frozen importlib."):
            return True
        frame = frame.f_back
    return False


def deferred(signum: int, frame: FrameType | None) -> bool:
    """True, and the signal delivered again shortly, when raising now would raise inside a
    ctypes call or an import; False when the handler can act now."""
    if not (in_ctypes_call(frame) or in_import(frame)):
        return False
    timer = threading.Timer(RETRY_S, os.kill, (os.getpid(), signum))
    timer.daemon = True
    timer.start()
    return True


def raise_interrupt(signum: int, frame: FrameType | None) -> None:
    """The handler of SIGINT and SIGTERM: a KeyboardInterrupt where Python code can catch it."""
    if not deferred(signum, frame):
        raise KeyboardInterrupt


Handlers = dict[int, Any]
_HELD: list[int] = []


def _hold(signum: int, frame: FrameType | None) -> None:
    _HELD.append(signum)


def hold() -> None:
    """Until :func:`install`: a SIGINT or SIGTERM is only noted (for the CLI's very first
    lines, before ``main`` runs: an interrupt raised in the middle of an import would be
    a traceback). :func:`install` then raises it as KeyboardInterrupt."""
    if threading.current_thread() is threading.main_thread():
        for sig in STOP_SIGNALS:
            if signal.getsignal(sig) is not signal.SIG_IGN:
                signal.signal(sig, _hold)


def deliver_held() -> None:
    """Raise the interrupt that came while :func:`hold` was in place, if one did."""
    if _HELD:
        _HELD.clear()
        raise KeyboardInterrupt


def install() -> Handlers:
    """SIGINT and SIGTERM raise KeyboardInterrupt from now on, unless the parent process had
    the signal ignored (a background job keeps ignoring Ctrl-C); the handlers replaced, for
    :func:`restore`. Main thread only (elsewhere nothing changes)."""
    if threading.current_thread() is not threading.main_thread():
        return {}
    return {sig: signal.signal(sig, raise_interrupt) for sig in STOP_SIGNALS
            if signal.getsignal(sig) is not signal.SIG_IGN}


def restore(previous: Handlers) -> None:
    """Put back the handlers :func:`install` replaced (a test calling the CLI in-process)."""
    for sig, handler in previous.items():
        signal.signal(sig, handler if handler is not None else signal.SIG_DFL)


def is_interrupt(exc: BaseException | None) -> bool:
    """``exc`` is a KeyboardInterrupt, or an exception that stands for one: ctypes'
    ArgumentError naming it, or any exception caused by or raised while handling one."""
    seen: set[int] = set()
    while exc is not None and id(exc) not in seen:
        seen.add(id(exc))
        if isinstance(exc, KeyboardInterrupt):
            return True
        if (type(exc).__module__, type(exc).__name__) == ("ctypes", "ArgumentError") \
                and _WRAPPED.match(str(exc)):
            return True
        exc = exc.__cause__ or exc.__context__
    return False
