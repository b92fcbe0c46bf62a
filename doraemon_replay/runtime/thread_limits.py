"""One thread for BLAS and OpenCV while a log is replayed or evaluated.

The matrix products of the agent and of the paper AORI are small (thousands of points by a
few columns): a BLAS thread pool only adds hand-offs, which cost milliseconds on a busy
machine, and its idle workers spin against the reader's and decoders' threads (eval with
the paper AORI: 7-9 % of its time, measured on 100 logs). The results are the same (the
pool splits rows and columns, never a dot product). OpenCV's pool is the same story for a
replay's small calls (a frame's channel swap on the decoding threads, the exploration
grid's sums): its workers spin after each call, which cost more CPU than the calls (0.4
ms a step at 640x360, and the replaying thread waited on them); the replay's threads are
the parallelism. Every one of those OpenCV operations is per-pixel integer work, the same
on any thread.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from typing import Any

import cv2


@contextlib.contextmanager
def one_blas_thread() -> Iterator[None]:
    """BLAS and OpenCV on one thread each inside the block (restored after it)."""
    global _CONTROLLER
    cv_threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        if _CONTROLLER is None:
            try:
                from threadpoolctl import ThreadpoolController
            except ImportError:  # pragma: no cover - threadpoolctl is a core dependency
                yield
                return
            _CONTROLLER = ThreadpoolController()  # finding the libraries is the slow part: once
        with _CONTROLLER.limit(limits=1, user_api="blas"):
            yield
    finally:
        cv2.setNumThreads(cv_threads)


_CONTROLLER: Any = None
