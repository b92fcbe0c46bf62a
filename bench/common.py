"""Helpers for ``make bench``: a flat results file of named figures with units, the machine
it ran on, and timing by marginal cost (start-up cancels out)."""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

RESULTS = Path(__file__).resolve().parent / "results.json"
MACHINE_KEY = "_machine"
LIBRARIES = ("numpy", "scipy", "mcap", "zstandard", "opencv-python-headless", "protobuf",
             "mujoco", "torch", "rerun-sdk")


def save(figures: dict[str, tuple[float, str]]) -> None:
    """Merge figures into ``bench/results.json`` ({name: {"value": v, "unit": u}}) and print
    them, one figure per line with its unit."""
    data = json.loads(RESULTS.read_text()) if RESULTS.exists() else {}
    for name, (value, unit) in figures.items():
        data[name] = {"value": round(float(value), 4), "unit": unit}
    RESULTS.write_text(json.dumps(data, indent=2, sort_keys=True) + "\n")
    width = max(len(n) for n in figures)
    for name, (value, unit) in figures.items():
        print(f"  {name:<{width}}  {value:>12.4f}  {unit}")


def save_machine() -> dict[str, object]:
    """Record the machine the figures come from (cores, CPU, Python, library versions, load)."""
    from importlib.metadata import PackageNotFoundError, version

    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    libs: dict[str, str] = {}
    for name in LIBRARIES:
        try:
            libs[name] = version(name)
        except PackageNotFoundError:
            libs[name] = "absent"
    try:
        load = [round(v, 2) for v in os.getloadavg()]
    except OSError:
        load = []
    info: dict[str, object] = {
        "cores": os.cpu_count(), "cpu": cpu, "python": platform.python_version(),
        "platform": platform.platform(), "libraries": libs, "load_average_1_5_15_min": load,
        "date_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
    data = json.loads(RESULTS.read_text()) if RESULTS.exists() else {}
    data[MACHINE_KEY] = info
    RESULTS.write_text(json.dumps(data, indent=2, sort_keys=True) + "\n")
    return info


ROOT = Path(__file__).resolve().parents[1]


def marginal_ms(small: list[float], large: list[float], extra_steps: int) -> float:
    """Milliseconds per step of the ``extra_steps`` a large run has over a small one, from
    the best (least disturbed) time of each over the rounds. The best of each difference
    would pick a round whose small run a neighbour happened to slow, and so understate it."""
    return (min(large) - min(small)) / extra_steps * 1000


def doraemon(*args: str, checkout: Path | None = None) -> tuple[float, float]:
    """(wall seconds, CPU seconds) of one ``doraemon`` CLI call, as a user runs it (the entry
    point's own module, with this checkout first on the path). CPU time (user + system of the
    process and its threads) is what the call costs when the machine is shared."""
    import resource

    env = {**os.environ, "PYTHONPATH": os.pathsep.join(
        [str(checkout or ROOT), *filter(None, [os.environ.get("PYTHONPATH")])])}
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    res = subprocess.run([sys.executable, "-m", "doraemon_replay.cli.main", *args],
                         capture_output=True, text=True, env=env, cwd=checkout)
    dt = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if res.returncode != 0:
        raise RuntimeError(f"doraemon {args[0]} exited {res.returncode}: "
                           f"{(res.stderr or res.stdout).strip()[-400:]}")
    cpu = (after.ru_utime + after.ru_stime) - (before.ru_utime + before.ru_stime)
    return dt, cpu


HWM_SNIPPET = """
def _vm_hwm_mib():
    for line in open('/proc/self/status'):
        if line.startswith('VmHWM:'):
            return int(line.split()[1]) / 1024.0
    return float('nan')
"""


def peak_rss_mib(code: str, *args: str) -> float:
    """Peak resident memory of ``code`` run in a fresh interpreter (VmHWM, which, unlike
    ru_maxrss, does not count the parent's pages inherited before exec)."""
    out = subprocess.run([sys.executable, "-c", HWM_SNIPPET + code + "\nprint(_vm_hwm_mib())",
                          *args], check=True, capture_output=True, text=True).stdout
    return float(out.strip().splitlines()[-1])
