"""Tables: per-episode rows to a grouped summary laid out like the paper's, with seeded
bootstrap confidence intervals: of each group's SR and SPL, and of the difference of every
metric between each group and the first one (the baseline of an ablation table)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import pandas as pd

SUMMARY_METRICS: tuple[tuple[str, str, float], ...] = (
    # (column, heading, scale): SR, SPL and AORI in percent as the paper prints them
    ("success", "SR (%)", 100.0), ("spl", "SPL (%)", 100.0),
    ("aori_paper", "AORI paper (%)", 100.0), ("aori_position", "AORI position (%)", 100.0),
    ("steps", "steps", 1.0), ("discrete_steps", "discrete steps", 1.0),
)
BOOTSTRAP_SEED = 20251213
BOOTSTRAP_SAMPLES = 2000


def summarise(rows: pd.DataFrame, by: Sequence[str]) -> pd.DataFrame:
    present = [c for c in by if c in rows.columns]
    groups = rows.groupby(present, dropna=False) if present else [((), rows)]
    out = []
    for key, g in groups:
        key = key if isinstance(key, tuple) else (key,)
        rec: dict[str, Any] = dict(zip(present, key, strict=True))
        rec["episodes"] = len(g)
        for col, head, scale in SUMMARY_METRICS:
            vals = pd.to_numeric(g[col], errors="coerce").dropna() if col in g else pd.Series([])
            rec[head] = float(vals.mean() * scale) if len(vals) else float("nan")
        for col, head in (("success", "SR 95% CI"), ("spl", "SPL 95% CI")):
            vals = pd.to_numeric(g[col], errors="coerce").dropna() if col in g else pd.Series([])
            if len(vals):
                lo, hi = bootstrap_mean(vals.to_numpy(dtype=float) * 100.0)
                rec[head] = f"[{lo:.0f}, {hi:.0f}]"
        out.append(rec)
    return pd.DataFrame(out)


def bootstrap_mean(a: np.ndarray, *, seed: int = BOOTSTRAP_SEED,
                   samples: int = BOOTSTRAP_SAMPLES) -> tuple[float, float]:
    """The 95% percentile interval of the mean of ``a`` (seeded resampling)."""
    rng = np.random.default_rng(seed)
    a = np.asarray(a, float)
    means = a[rng.integers(0, len(a), size=(samples, len(a)))].mean(axis=1)
    lo, hi = np.percentile(means, [2.5, 97.5])
    return float(lo), float(hi)


def bootstrap_difference(a: np.ndarray, b: np.ndarray, *, seed: int = BOOTSTRAP_SEED,
                         samples: int = BOOTSTRAP_SAMPLES) -> tuple[float, float, float]:
    """Mean(b) - mean(a) and its 95% percentile interval, resampling each group (seeded)."""
    rng = np.random.default_rng(seed)
    a, b = np.asarray(a, float), np.asarray(b, float)
    ia = rng.integers(0, len(a), size=(samples, len(a)))
    ib = rng.integers(0, len(b), size=(samples, len(b)))
    diffs = b[ib].mean(axis=1) - a[ia].mean(axis=1)
    lo, hi = np.percentile(diffs, [2.5, 97.5])
    return float(b.mean() - a.mean()), float(lo), float(hi)


def differences(rows: pd.DataFrame, by: Sequence[str]) -> list[dict[str, Any]] | None:
    present = [c for c in by if c in rows.columns]
    if not present:
        return None
    groups = list(rows.groupby(present, dropna=False))
    if len(groups) < 2:
        return None
    (ka, ga), others = groups[0], groups[1:]
    out = []
    for kb, gb in others:
        for col, head, scale in SUMMARY_METRICS:
            if col not in rows:
                continue
            a = pd.to_numeric(ga[col], errors="coerce").dropna().to_numpy() * scale
            b = pd.to_numeric(gb[col], errors="coerce").dropna().to_numpy() * scale
            if len(a) == 0 or len(b) == 0:
                continue
            d, lo, hi = bootstrap_difference(a, b)
            out.append({"metric": head, "difference": d, "ci_low": lo, "ci_high": hi,
                        "from": ka, "to": kb})
    return out


def format_summary(summary: pd.DataFrame, diffs: list[dict[str, Any]] | None,
                   notes: Sequence[str] = ()) -> str:
    lines = [summary.to_string(index=False, float_format=lambda v: f"{v:.1f}",
                               na_rep="-")]
    shown = None
    for d in diffs or ():
        if d["to"] != shown:
            shown = d["to"]
            lines.append(f"\ndifference ({_label(d['to'])} minus {_label(d['from'])}), "
                         f"95% bootstrap CI (seed {BOOTSTRAP_SEED}, {BOOTSTRAP_SAMPLES} resamples):")
        lines.append(f"  {d['metric']:<18} {d['difference']:+7.1f}  "
                     f"[{d['ci_low']:+.1f}, {d['ci_high']:+.1f}]")
    lines.extend(notes)
    return "\n".join(lines)


def _label(key: Any) -> str:
    return "/".join(map(str, key)) if isinstance(key, tuple) else str(key)
