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
