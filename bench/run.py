"""``make bench``: every benchmark of the toolkit, written to ``bench/results.json``.

Example:

    make bench            # or: .venv/bin/python bench/run.py
    .venv/bin/python bench/readme_table.py --write   # then the README's Numbers table

The log, replay, agent and evaluator figures run on logs that ``doraemon record`` writes
at 640x360 (with VLM, memory and embedding records); replay and eval are timed as
``doraemon`` CLI calls by their marginal cost per step, against plain reads of the same logs.
Speed goals live here, never in timed unit tests. Figures from one run are comparable with
each other (report ratios); these machines are noisy, so the machine and its load are saved.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import bench.view_bench as view_bench
from bench import (
    agent_bench,
    eval_bench,
    log_bench,
    ray_bench,
    replay_bench,
    report_bench,
    ros2_bench,
    sim_bench,
)
from bench.common import RESULTS, save, save_machine
from bench.workload import record_workload


def main() -> int:
    start = time.perf_counter()
    if RESULTS.exists():
        RESULTS.unlink()  # every figure in the file comes from this one run
    print("[simulator]")
    save(sim_bench.run())
    print("[workload] doraemon record ...")
    work = record_workload()
    try:
        print(f"  {len(work.logs)} logs, {work.steps} steps; each run reads them once and "
              f"{len(work.many) // len(work.logs)} times")
        for name, fn in (("agent", agent_bench.run), ("logs", log_bench.run),
                         ("replay", replay_bench.run), ("evaluators", eval_bench.run),
                         ("report", report_bench.run)):
            print(f"[{name}]")
            save(fn(work))
    finally:
        work.close()
    print("[ros2]")
    save(ros2_bench.run())
    print("[view]")
    save(view_bench.run())
    print("[ray]")
    save(ray_bench.run())
    info = save_machine()
    print(f"machine: {info['cores']} cores, {info['cpu']}, Python {info['python']}, "
          f"load {info['load_average_1_5_15_min']}")
    print(f"wrote {RESULTS} in {time.perf_counter() - start:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
