"""The logs every log-reading benchmark runs on: recorded by ``doraemon record`` at 640x360
(the default camera) with the stand-in's VLM records, memory nodes and embeddings, plus plain
readers (the ``mcap`` library, protobuf and OpenCV, nothing of ours) for the baselines."""

from __future__ import annotations

import os
import shutil
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from mcap.reader import make_reader

from bench.common import doraemon

HOUSE_SEED = 3
EPISODES = 5
PASSES = 20  # the "many" run reads every log this many times (hard links)
RGB, DEPTH, STEP = "/camera/rgb", "/camera/depth", "/doraemon/step"


@dataclass
class Workload:
    folder: Path
    logs: list[Path]  # as recorded
    many: list[Path]  # the same logs PASSES times over (hard links with their own names)
    steps: int  # steps in ``logs``

    @property
    def steps_many(self) -> int:
        return self.steps * PASSES

    def close(self) -> None:
        shutil.rmtree(self.folder, ignore_errors=True)


def record_workload(checkout: Path | None = None) -> Workload:
    """The bench's logs, recorded by this checkout's code (or ``checkout``'s)."""
    folder = Path(tempfile.mkdtemp(prefix="doraemon-bench-"))
    out = folder / "logs"
    doraemon("record", "--house-seed", str(HOUSE_SEED), "--episodes", str(EPISODES),
             "--out", str(out), checkout=checkout)
    logs = sorted(out.glob("*.mcap"))
    many_dir = folder / "many"
    many_dir.mkdir()
    many = []
    for k in range(PASSES):
        for p in logs:
            target = many_dir / f"pass{k}_{p.name}"
            os.link(p, target)
            many.append(target)
    steps = sum(count_steps(p) for p in logs)
    return Workload(folder, logs, many, steps)


def count_steps(path: Path) -> int:
    with path.open("rb") as fh:
        summary = make_reader(fh).get_summary()
    assert summary is not None and summary.statistics is not None
    ids = [cid for cid, ch in summary.channels.items() if ch.topic == STEP]
    return sum(summary.statistics.channel_message_counts.get(cid, 0) for cid in ids)


def decode_image(schema_name: str, data: bytes) -> np.ndarray:
    """What any reader of the file does: a RawImage is a buffer view, a CompressedImage a PNG."""
    if schema_name == "foxglove.RawImage":
        msg = RawImage.FromString(data)
        dtype = "<u2" if msg.encoding in ("16UC1", "mono16") else "u1"
        return np.frombuffer(msg.data, dtype=dtype).reshape(msg.height, -1)
    img = cv2.imdecode(np.frombuffer(CompressedImage.FromString(data).data, np.uint8),
                       cv2.IMREAD_UNCHANGED)
    assert img is not None
    return img


FRESH_READ = """
import json, sys
from pathlib import Path
from bench.workload import plain_read
topics, paths = sys.argv[1].split(","), [Path(p) for p in sys.argv[2:]]
plain_read(paths[:1], topics)  # warm-up: first-use costs of the libraries
print(json.dumps(plain_read(paths, topics)))
"""


def plain_read_fresh(paths: Sequence[Path], topics: Sequence[str]) -> tuple[float, float]:
    """:func:`plain_read` in a fresh process, as each ``doraemon`` call it is compared with
    runs (no state left by earlier benchmarks in this one: pools, heap, caches)."""
    import json
    import subprocess
    import sys

    from bench.common import ROOT

    # One BLAS thread: a plain read makes no matrix products, and the idle spin of
    # OpenBLAS's pool after numpy's import would count as the read's CPU time.
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "PYTHONPATH": os.pathsep.join(
        [str(ROOT), *filter(None, [os.environ.get("PYTHONPATH")])])}
    out = subprocess.run([sys.executable, "-c", FRESH_READ, ",".join(topics), *map(str, paths)],
                         capture_output=True, text=True, env=env, check=True).stdout
    wall, cpu = json.loads(out.strip().splitlines()[-1])
    return float(wall), float(cpu)


def plain_read(paths: Sequence[Path], topics: Sequence[str]) -> tuple[float, float]:
    """(wall, CPU) seconds to read every message of ``topics`` and decode its pixels, with
    plain libraries, in this process (no start-up to cancel)."""
    t0, c0 = time.perf_counter(), time.process_time()
    for p in paths:
        with p.open("rb") as fh:
            for schema, _, msg in make_reader(fh).iter_messages(topics=list(topics)):
                decode_image(schema.name, msg.data)
    return time.perf_counter() - t0, time.process_time() - c0
