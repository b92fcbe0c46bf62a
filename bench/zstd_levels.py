"""Bytes per chunk and compression time per chunk at each zstd level, on the chunks of logs that
``doraemon record`` wrote (the recorder writes one chunk per step, compressed by mcap's writer at
zstd's default level 3). How the level was chosen (docs/performance.md).

Example:

    doraemon record --house-seed 8181 --episodes 2 --max-steps 20 \\
        --set sim.width=640 --set sim.height=360 --out /tmp/z
    .venv/bin/python bench/zstd_levels.py /tmp/z/*.mcap
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import zstandard
from mcap.records import Chunk
from mcap.stream_reader import StreamReader


def chunks_of(paths: list[Path]) -> list[bytes]:
    out = []
    for p in paths:
        with p.open("rb") as f:
            for r in StreamReader(f, skip_magic=False, emit_chunks=True).records:
                if isinstance(r, Chunk):
                    out.append(zstandard.decompress(r.data, max_output_size=r.uncompressed_size)
                               if r.compression == "zstd" else bytes(r.data))
    return out


def main(argv: list[str]) -> int:
    chunks = chunks_of([Path(a) for a in argv])
    if not chunks:
        print("no chunks: name some .mcap logs")
        return 2
    n = len(chunks)
    print(f"{n} chunks, {sum(map(len, chunks)) / n / 1024:.1f} KiB each uncompressed")
    for level in (1, 2, 3, 4, 5, 6, 9):
        comp = zstandard.ZstdCompressor(level=level)
        t0 = time.perf_counter()
        size = sum(len(comp.compress(c)) for c in chunks)
        dt = time.perf_counter() - t0
        print(f"level {level}: {size / n / 1000:.1f} KB a chunk, {dt / n * 1000:.2f} ms a chunk")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
