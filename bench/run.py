"""``make bench``: every benchmark of the toolkit, written to ``bench/results.json``.

Example:

    make bench            # or: .venv/bin/python bench/run.py

Speed goals live here, never in timed unit tests. Figures from one run are
comparable with each other (report ratios); these machines are noisy.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench import agent_bench, eval_bench, log_bench, ray_bench, replay_bench, ros2_bench, sim_bench
from bench.common import RESULTS, save

SECTIONS = [("simulator", sim_bench.run), ("agent", agent_bench.run),
            ("logs", log_bench.run), ("replay", replay_bench.run),
            ("evaluators", eval_bench.run),
            ("ros2", ros2_bench.run)]
SECTIONS.append(("ray", ray_bench.run))


def main() -> int:
    start = time.perf_counter()
    for name, fn in SECTIONS:
        print(f"[{name}]")
        save(fn())
    print(f"wrote {RESULTS} in {time.perf_counter() - start:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
