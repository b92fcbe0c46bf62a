"""Helpers for ``make bench``: a flat results file of named figures with units."""

from __future__ import annotations

import json
from pathlib import Path

RESULTS = Path(__file__).resolve().parent / "results.json"


def save(figures: dict[str, tuple[float, str]]) -> None:
    """Merge figures into ``bench/results.json`` ({name: {"value": v, "unit": u}}) and print them."""
    data = json.loads(RESULTS.read_text()) if RESULTS.exists() else {}
    for name, (value, unit) in figures.items():
        data[name] = {"value": round(float(value), 4), "unit": unit}
    RESULTS.write_text(json.dumps(data, indent=2, sort_keys=True) + "\n")
    width = max(len(n) for n in figures)
    for name, (value, unit) in figures.items():
        print(f"  {name:<{width}}  {value:>12.4f}  {unit}")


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
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-c", HWM_SNIPPET + code + "\nprint(_vm_hwm_mib())",
                          *args], check=True, capture_output=True, text=True).stdout
    return float(out.strip().splitlines()[-1])
