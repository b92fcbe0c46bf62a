"""Ctrl-C and SIGTERM as one KeyboardInterrupt, from a process's first line to its last.

- :func:`install` puts the handlers in place before anything heavy is imported, so a
  signal in a verb's first moments is "interrupted" (exit 130) like any other;
- :func:`raise_interrupt` never raises inside ctypes' argument conversion: a
  KeyboardInterrupt raised there comes out as ``ctypes.ArgumentError("argument 1:
  KeyboardInterrupt: ")``, which no ``except KeyboardInterrupt`` sees (PyOpenGL's EGL
  handles convert in Python, in every ``eglMakeCurrent`` of a MuJoCo render);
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
RETRY_S = 0.01  # how soon a deferred signal is delivered again
_WRAPPED = re.compile(r"argument \d+: KeyboardInterrupt\b")


def in_ctypes_call(frame: FrameType | None) -> bool:
    """Whether ``frame`` (where a signal handler interrupted) is ctypes' or PyOpenGL's code."""
    name = frame.f_globals.get("__name__", "") if frame is not None else ""
    return any(name == m or name.startswith(m + ".") for m in _CTYPES_MODULES)


def deferred(signum: int, frame: FrameType | None) -> bool:
    """True, and the signal delivered again shortly, when raising now would raise inside a
    ctypes call; False when the handler can act now."""
    if not in_ctypes_call(frame):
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


def install() -> Handlers:
    """SIGINT and SIGTERM raise KeyboardInterrupt from now on, unless the parent process had
    the signal ignored (a background job keeps ignoring Ctrl-C); the handlers replaced, for
    :func:`restore`. Main thread only (elsewhere nothing changes)."""
    if threading.current_thread() is not threading.main_thread():
        return {}
    return {sig: signal.signal(sig, raise_interrupt) for sig in (signal.SIGINT, signal.SIGTERM)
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
