"""``vlm.requests_per_minute``: one pace for the live VLM requests of a whole run.

The cap holds across every worker of the run, local processes and Ray tasks
alike: request starts are spaced at least ``60 / requests_per_minute``
seconds apart (so no minute ever holds more than the cap, and no burst hits
the provider's per-second limit either). The slot bookkeeping lives where all
workers reach it:

- local runs (``--workers K``): a small file under an exclusive ``flock``;
- Ray runs: a named actor of the job.

The driver sets it up (:func:`local_pace`, or the Ray executor), and names it
in the environment variable :data:`ENV`, which spawned processes inherit and
the Ray job's runtime environment carries. The live clients (Gemini, OpenAI-
compatible) call :func:`pace` from an httpx request hook (:data:`PACED`), so
every HTTP request waits its turn right before it is sent, retries included;
with nothing set up it returns at once. The
per-episode budget (``vlm.budget_*``) stays per episode. Pacing changes when
requests are sent, never what is sent or logged.
"""

from __future__ import annotations

import fcntl
import os
import tempfile
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from typing import Any

ENV = "DORAEMON_VLM_PACE"
NAMESPACE = "doraemon"

_actors: dict[str, Any] = {}


def _on_request(_request: object) -> None:
    pace()


# httpx event hooks of the live clients: every HTTP request (retries too) waits its turn.
PACED: dict[str, list[Callable[[Any], None]]] = {"request": [_on_request]}


def interval_s(requests_per_minute: int) -> float:
    return 60.0 / requests_per_minute


def pace() -> None:
    """Wait for this process's turn to send one live VLM request (see the module docstring)."""
    spec = os.environ.get(ENV)
    if not spec:
        return
    interval, _, where = spec.partition("@")
    kind, _, target = where.partition(":")
    if kind == "file":
        delay = _file_slot(target, float(interval))
    elif kind == "ray":
        delay = _ray_slot(target)
    else:  # pragma: no cover - only this module writes the variable
        raise ValueError(f"{ENV}={spec!r} is not a pace this version writes")
    if delay > 0:
        time.sleep(delay)


def _file_slot(path: str, interval: float) -> float:
    with open(path, "r+") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            text = fh.read().strip()
            now = time.time()
            slot = max(now, float(text) if text else 0.0)
            fh.seek(0)
            fh.truncate()
            fh.write(repr(slot + interval))
            fh.flush()
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)
    return slot - now


def _ray_slot(name: str) -> float:
    import ray

    actor = _actors.get(name)
    if actor is None:
        actor = _actors[name] = ray.get_actor(name, namespace=NAMESPACE)
    return float(ray.get(actor.slot.remote()))


@contextmanager
def local_pace(requests_per_minute: int) -> Iterator[None]:
    """Pace this process and the processes it starts; nothing when the cap is 0 (off)."""
    if requests_per_minute <= 0:
        yield
        return
    fd, path = tempfile.mkstemp(prefix="doraemon-pace-")
    os.close(fd)
    old = os.environ.get(ENV)
    os.environ[ENV] = f"{interval_s(requests_per_minute)!r}@file:{path}"
    try:
        yield
    finally:
        restore_env(old)
        os.unlink(path)


class Paced:
    """A local executor (serial or process pool) whose run is paced at ``requests_per_minute``."""

    def __init__(self, inner: Any, requests_per_minute: int) -> None:
        self.inner = inner
        self.requests_per_minute = requests_per_minute

    def run(self, fn: Callable[[Any], Any], items: Sequence[Any]) -> Iterator[tuple[int, Any]]:
        with local_pace(self.requests_per_minute):
            yield from self.inner.run(fn, items)


class Pacer:
    """The slots of a Ray run (a named actor: every task of the job asks it)."""

    def __init__(self, interval: float) -> None:
        self.interval = interval
        self.next = 0.0

    def slot(self) -> float:
        now = time.monotonic()
        start = max(now, self.next)
        self.next = start + self.interval
        return start - now


def announce_ray_pace(requests_per_minute: int, name: str) -> str | None:
    """Name the Ray pace ``name`` in :data:`ENV` (before ``ray.init``, so the runtime
    environment carries it); returns the previous value to restore."""
    old = os.environ.get(ENV)
    os.environ[ENV] = f"{interval_s(requests_per_minute)!r}@ray:{name}"
    return old


def start_ray_pace(ray: Any, requests_per_minute: int, name: str) -> Any:
    return ray.remote(num_cpus=0)(Pacer).options(name=name, namespace=NAMESPACE).remote(
        interval_s(requests_per_minute))


def restore_env(old: str | None) -> None:
    if old is None:
        os.environ.pop(ENV, None)
    else:
        os.environ[ENV] = old
