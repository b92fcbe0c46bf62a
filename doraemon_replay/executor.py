"""The one executor seam for parallel work (a local process pool now; Ray or another
engine can plug in behind the same two calls).

Tasks are plain picklable callables and arguments; results come back as
``(index, result)`` in completion order, so callers print progress as work
finishes while every output file stays independent of the worker count.
"""

from __future__ import annotations

import multiprocessing
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from typing import Any, Protocol, TypeVar

T = TypeVar("T")
R = TypeVar("R")


class Executor(Protocol):
    def run(self, fn: Callable[[T], R], items: Sequence[T]) -> Iterator[tuple[int, R]]: ...


class SerialExecutor:
    """In this process, in order (``--workers 1``)."""

    def run(self, fn: Callable[[T], R], items: Sequence[T]) -> Iterator[tuple[int, R]]:
        for i, item in enumerate(items):
            yield i, fn(item)


class ProcessExecutor:
    """A pool of ``workers`` fresh (spawned) processes: no GL context or RNG is inherited."""

    def __init__(self, workers: int) -> None:
        self.workers = workers

    def run(self, fn: Callable[[T], R], items: Sequence[T]) -> Iterator[tuple[int, R]]:
        ctx = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(max_workers=self.workers, mp_context=ctx) as pool:
            pending: dict[Any, int] = {pool.submit(fn, item): i for i, item in enumerate(items)}
            while pending:
                done, _ = wait(pending, return_when=FIRST_COMPLETED)
                for fut in sorted(done, key=lambda f: pending[f]):
                    yield pending.pop(fut), fut.result()


def make_executor(workers: int) -> Executor:
    return SerialExecutor() if workers <= 1 else ProcessExecutor(workers)


def prefetch(fn: Callable[[T], R], items: Iterator[T] | Sequence[T], *, ahead: int = 4,
             threads: int = 2) -> Iterator[R]:
    """``map(fn, items)`` in order, computed up to ``ahead`` items early on a few threads.

    For work that releases the GIL (PNG decoding): it overlaps the caller's own
    work without changing any result or its order. Memory stays bounded by
    ``ahead``.
    """
    from collections import deque
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(max_workers=threads, thread_name_prefix="doraemon-prefetch") as pool:
        queue: deque[Any] = deque()
        source = iter(items)
        for item in source:
            queue.append(pool.submit(fn, item))
            if len(queue) >= ahead:
                yield queue.popleft().result()
        while queue:
            yield queue.popleft().result()
