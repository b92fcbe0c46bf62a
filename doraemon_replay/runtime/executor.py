"""The one executor seam for parallel work (a local process pool now; Ray or another
engine can plug in behind the same two calls).

Tasks are plain picklable callables and arguments; results come back as
``(index, result)`` in completion order, so callers print progress as work
finishes while every output file stays independent of the worker count.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import signal
import threading
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from typing import Any, Protocol, TypeVar

from doraemon_replay.errors import DoraemonError
from doraemon_replay.runtime import interrupts

T = TypeVar("T")
R = TypeVar("R")


class Executor(Protocol):
    def run(self, fn: Callable[[T], R], items: Sequence[T]) -> Iterator[tuple[int, R]]: ...


class SerialExecutor:
    """In this process, in order (``--workers 1``). SIGTERM stops it as Ctrl-C does."""

    def run(self, fn: Callable[[T], R], items: Sequence[T]) -> Iterator[tuple[int, R]]:
        with _handling((signal.SIGTERM,), interrupts.raise_interrupt):
            for i, item in enumerate(items):
                yield i, fn(item)


class ProcessExecutor:
    """A pool of ``workers`` fresh (spawned) processes: no GL context or RNG is inherited.

    Ctrl-C (SIGINT to the whole process group) and ``kill -INT`` / ``kill -TERM``
    of this process alone stop the pool the same way: each worker finishes the
    task in progress as interrupted (the task sees KeyboardInterrupt: a recorder
    closes its log marked ``interrupted``), starts no other, and prints nothing;
    then :meth:`run` raises KeyboardInterrupt (exit 130) once every worker is done.
    """

    def __init__(self, workers: int) -> None:
        self.workers = workers

    def run(self, fn: Callable[[T], R], items: Sequence[T]) -> Iterator[tuple[int, R]]:
        ctx = multiprocessing.get_context("spawn")
        stop = _Stop()
        with ProcessPoolExecutor(max_workers=self.workers, mp_context=ctx,
                                 initializer=_worker_init) as pool:
            with _handling((signal.SIGINT, signal.SIGTERM), lambda *_: stop.request(pool)):
                with _blocked(STOP_SIGNALS):  # the workers start here, and start with it
                    pending: dict[Any, int] = {pool.submit(_Task(fn), item): i
                                               for i, item in enumerate(items)}
                while pending:
                    done, _ = wait(pending, timeout=0.5, return_when=FIRST_COMPLETED)
                    for fut in sorted(done, key=lambda f: pending[f]):
                        index = pending.pop(fut)
                        if fut.cancelled():
                            continue
                        try:
                            result = fut.result()
                        except BrokenProcessPool:
                            if stop.requested:  # a worker the stop reached as it started
                                raise KeyboardInterrupt from None
                            raise
                        if not isinstance(result, _Interrupted):
                            yield index, result
                    if stop.requested:
                        for fut in pending:
                            fut.cancel()
        if stop.requested:
            raise KeyboardInterrupt


class _Stop:
    """The parent's side of a stop: tell every worker once, remember it."""

    def __init__(self) -> None:
        self.requested = False

    def request(self, pool: ProcessPoolExecutor) -> None:
        if self.requested:
            return
        self.requested = True
        for proc in list(getattr(pool, "_processes", {}).values()):
            with contextlib.suppress(OSError, AttributeError, TypeError):
                os.kill(proc.pid, signal.SIGTERM)


@dataclass(frozen=True)
class _Interrupted:
    """What a worker returns for a task it stopped (or never started) on a stop request."""

    started: bool


class _Task:
    """``fn`` as a worker runs it: marked busy, and a stop turns into a quiet result."""

    def __init__(self, fn: Callable[[Any], Any]) -> None:
        self.fn = fn

    def __call__(self, item: Any) -> Any:
        global _BUSY
        if _STOPPING:
            return _Interrupted(started=False)
        _BUSY = True
        try:
            return self.fn(item)
        except KeyboardInterrupt:
            return _Interrupted(started=True)
        except Exception as exc:
            if interrupts.is_interrupt(exc):  # the stop, wrapped by ctypes on its way up
                return _Interrupted(started=True)
            raise
        finally:
            _BUSY = False


_BUSY = False
_STOPPING = False


STOP_SIGNALS = interrupts.STOP_SIGNALS


@contextlib.contextmanager
def _blocked(signals: Sequence[int]) -> Iterator[None]:
    """``signals`` held back in this thread for the block (a signal that comes meanwhile is
    delivered at its end), and in every process started in it: a spawned worker inherits
    the mask, so a Ctrl-C or a stop while its interpreter starts waits for its handlers
    (:func:`_worker_init`) instead of killing it (the pool would then be broken)."""
    from multiprocessing import resource_tracker

    # Started first: starting it unblocks these signals again (it protects itself the same way).
    resource_tracker.ensure_running()
    old = signal.pthread_sigmask(signal.SIG_BLOCK, signals)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


def _worker_init() -> None:
    """In each worker: Ctrl-C reaches the parent, which stops the workers with SIGTERM."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, _worker_stop)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, STOP_SIGNALS)  # held back since the start


def _worker_stop(signum: int, frame: Any) -> None:
    global _STOPPING
    _STOPPING = True
    if _BUSY and not interrupts.deferred(signum, frame):  # never inside a ctypes call
        raise KeyboardInterrupt


@contextlib.contextmanager
def _handling(signals: Sequence[int], handler: Callable[[int, Any], None]) -> Iterator[None]:
    """Install ``handler`` for ``signals`` (main thread only) and restore the old ones."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = {s: signal.signal(s, handler) for s in signals}
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)


@dataclass(frozen=True)
class _Failed:
    """A task's DoraemonError, as its worker returns it."""

    error: DoraemonError


class _CarryErrors:
    """``fn``, returning the DoraemonError it raises instead of raising it in the worker."""

    def __init__(self, fn: Callable[[Any], Any]) -> None:
        self.fn = fn

    def __call__(self, item: Any) -> Any:
        try:
            return self.fn(item)
        except DoraemonError as exc:
            return _Failed(exc)


def each(executor: Executor, fn: Callable[[T], R], items: Sequence[T]
         ) -> Iterator[tuple[int, R | DoraemonError]]:
    """``executor.run(fn, items)``, where an item whose task raises a :class:`DoraemonError`
    yields that exception (raised in the worker, carried back pickled, exit code intact) and
    the other items go on; any other exception (a bug) or an interrupt still ends the run.
    """
    for index, result in executor.run(_CarryErrors(fn), items):
        yield index, result.error if isinstance(result, _Failed) else result


def make_executor(workers: int) -> Executor:
    return SerialExecutor() if workers <= 1 else ProcessExecutor(workers)


def prefetch(fn: Callable[[T], R], items: Iterator[T] | Sequence[T], *, ahead: int = 4,
             threads: int = 2, name: str = "doraemon-prefetch") -> Iterator[R]:
    """``map(fn, items)`` in order, computed up to ``ahead`` items early on a few threads.

    For work that releases the GIL (PNG decoding, hashing, decompression): it overlaps
    the caller's own work without changing any result or its order. Memory stays
    bounded by ``ahead``. The threads are a long-lived pool per ``name`` (starting
    threads for every log cost more than a short log's decoding); called on one of
    that pool's own threads, it maps in place, as a task there must not wait on the
    pool it runs in. An error of ``fn`` is raised in its item's place; an error of
    ``items`` itself after the results of the items before it.
    """
    from collections import deque

    if threading.current_thread().name.startswith(f"{name}_"):
        yield from map(fn, items)
        return
    pool = _pool(name, threads)
    ahead = max(ahead, 1)  # the item waited for is always in flight (0 mapped nothing)
    queue: deque[Any] = deque()
    source = iter(items)
    failed: list[Exception] = []

    def pull() -> bool:
        """Submit the next item; False once there is none (or ``items`` failed)."""
        if failed:
            return False
        try:
            item = next(source)
        except StopIteration:
            return False
        except Exception as exc:  # raised once the results before it are handed on
            failed.append(exc)
            return False
        queue.append(pool.submit(fn, item))
        return True

    try:
        # The first result goes on as soon as it is ready, not once ``ahead`` items are in
        # flight: a short log's first step does not wait for its fourth frame.
        while len(queue) < ahead and (not queue or not queue[0].done()) and pull():
            pass
        while queue:
            result = queue.popleft().result()
            # The next item is submitted before this result goes on, so the pool works
            # while the caller does (handing a ready result on first left the pool idle
            # for the caller's whole turn, and the caller then waited for a whole item);
            # two while the queue is short of ``ahead``, so it fills up.
            if pull() and len(queue) < ahead:
                pull()
            yield result
        if failed:
            raise failed[0]
    finally:  # a caller that stops early: what has not started never runs
        for fut in queue:
            fut.cancel()


_POOLS: dict[tuple[str, int], Any] = {}
_POOLS_LOCK = threading.Lock()


def _pool(name: str, threads: int) -> Any:
    """The thread pool ``name`` of ``threads`` threads, started on first use."""
    from concurrent.futures import ThreadPoolExecutor

    with _POOLS_LOCK:
        pool = _POOLS.get((name, threads))
        if pool is None:
            pool = _POOLS[(name, threads)] = ThreadPoolExecutor(
                max_workers=threads, thread_name_prefix=name)
        return pool


if hasattr(os, "register_at_fork"):  # a forked child has none of its parent's threads
    os.register_at_fork(after_in_child=_POOLS.clear)
