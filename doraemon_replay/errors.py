"""One exception hierarchy for the whole toolkit.

Every error a user can act on derives from :class:`DoraemonError` and carries
the exit code of the CLI's table (README, "Exit codes"). The CLI prints
``str(error)`` as one line on standard error; the message says what went
wrong, where, and what to do.
"""

from __future__ import annotations

from typing import Any

# The CLI's documented exit-code table, in one place.
EXIT_OK = 0
EXIT_CHECK_FAILED = 1
EXIT_USAGE = 2
EXIT_INPUT = 3
EXIT_SERVICE = 4
EXIT_INTERRUPTED = 130


class DoraemonError(Exception):
    """Base class of every error the toolkit raises on purpose.

    Every subclass pickles, whatever its constructor takes: a worker's error travels back
    to the CLI (a process pool, Ray) with its message, exit code and attributes intact.
    """

    exit_code: int = EXIT_INPUT

    def __reduce__(self) -> tuple[Any, ...]:
        return (_rebuilt, (type(self), self.args, dict(self.__dict__)))


def _rebuilt(cls: type[DoraemonError], args: tuple[Any, ...], state: dict[str, Any]
             ) -> DoraemonError:
    """A pickled error as it was raised, without calling its class's own ``__init__``."""
    exc = cls.__new__(cls, *args)
    Exception.__init__(exc, *args)
    exc.__dict__.update(state)
    return exc


class UsageError(DoraemonError):
    """A bad flag, a bad value or an unknown configuration key (exit 2)."""

    exit_code = EXIT_USAGE


class ConfigError(UsageError):
    """An override names no configuration key or has a value of the wrong type."""


class InputError(DoraemonError):
    """An input file or value that cannot be used: unreadable, foreign, invalid (exit 3)."""

    exit_code = EXIT_INPUT


class HouseError(InputError):
    """A house that cannot be generated, compiled or used for an episode."""


class ServiceError(DoraemonError):
    """An external service (a VLM endpoint) failed after its retries (exit 4)."""

    exit_code = EXIT_SERVICE


class CheckFailed(DoraemonError):
    """A check found a difference or damage: replay divergence, doctor verdict (exit 1)."""

    exit_code = EXIT_CHECK_FAILED
