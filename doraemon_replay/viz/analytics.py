"""Rerun without its usage analytics: no connection beyond 127.0.0.1 unless the user asks.

Rerun's viewer and server (the ``rerun`` binary, and the SDK built into this process)
send anonymous usage events to ``tel.rerun.io`` once a user's first session is over: a
DNS query and an HTTPS connection from a command that the README says stays on the
loopback. rerun-sdk 0.47 has no variable that only turns analytics off; its analytics
crate turns them off whenever ``CI`` is set ("Analytics disabled on CI"), unless
``FORCE_RERUN_ANALYTICS`` asks for them. So every Rerun process the toolkit starts gets
``CI=1``, as Ray gets ``RAY_USAGE_STATS_ENABLED=0`` (``executor_ray``); a user who sets
``FORCE_RERUN_ANALYTICS`` has asked for them and keeps them. ``rerun analytics disable``
turns them off for good, for the user's own ``rerun`` commands too.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator, Mapping

ANALYTICS_OFF = {"CI": "1"}


def rerun_env(base: Mapping[str, str] | None = None) -> dict[str, str]:
    """The environment for a ``rerun`` process the toolkit starts: ``base`` (default: this
    process's) with Rerun's analytics off."""
    env = dict(os.environ if base is None else base)
    for name, value in ANALYTICS_OFF.items():
        env.setdefault(name, value)  # a CI that sets CI keeps its own value (any value works)
    return env


@contextlib.contextmanager
def analytics_off() -> Iterator[None]:
    """Rerun's analytics off in this process (and in a viewer it spawns) for the block; the
    environment is put back after it, so nothing else in the process sees ``CI``. Rerun
    decides once, when its SDK first starts analytics, so a block around all of the
    process's Rerun calls keeps them off for its whole life."""
    added = {k: v for k, v in ANALYTICS_OFF.items() if k not in os.environ}
    os.environ.update(added)
    try:
        yield
    finally:
        for name in added:
            os.environ.pop(name, None)
