"""``doraemon report`` over 100 logs recorded by ``doraemon record`` at 640x360 (the workload's
logs, hard-linked under their own names): the wall and CPU time of the CLI call as a user runs
it (start-up included) and the size of the page, against the goals of 10 s and 5 MB."""

from __future__ import annotations

import math
import tempfile
from pathlib import Path

from bench.common import doraemon
from bench.workload import Workload

LOGS = 100


def run(work: Workload, rounds: int = 3) -> dict[str, tuple[float, str]]:
    logs = [str(p) for p in work.many[:LOGS]]
    walls, cpus, size = [], [], 0
    with tempfile.TemporaryDirectory(prefix="report-bench-") as tmp:
        out = Path(tmp) / "report.html"
        for _ in range(rounds):
            wall, cpu = doraemon("report", *logs, "--out", str(out), "--force")
            walls.append(wall)
            cpus.append(cpu)
            size = out.stat().st_size
    figs = {"report_logs": (float(len(logs)), "logs"),
            "report_100_logs_s": (min(walls), "s"),
            "report_100_logs_cpu_s": (min(cpus), "s"),
            "report_100_logs_mb": (size / 1e6, "MB")}
    assert all(math.isfinite(v) for v, _ in figs.values())
    return figs
