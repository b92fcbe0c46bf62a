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


AORI_NOTE = ("AORI paper: the paper's variant over the camera's visible region (grid {grid} m, "
             "explore threshold {thr}); AORI position: the authors' code's variant (grid "
             "{pgrid} m, disk {prad} m around the position). Lower is better.")


def table_notes(rows: pd.DataFrame) -> list[str]:
    """The notes every summary table carries: both AORI variants, what the VLM backend is
    (the stand-in's numbers are not a VLM's) and the discrete step sizes."""
    from doraemon_replay.config import Config

    a = Config().aori
    notes = [AORI_NOTE.format(grid=a.grid, thr=a.explore_threshold, pgrid=a.position_grid,
                              prad=a.position_radius)]
    backends = ({str(b) for b in rows["vlm_backend"].dropna().unique()}
                if "vlm_backend" in rows else set())
    if any(b.startswith("standin") for b in backends):
        notes.append("vlm = standin:<profile>: the offline stand-in answers from each request "
                     "alone (prompt, images, what a detector sees) with the profile's assumed "
                     "error rates; these are a stand-in's numbers on MuJoCo houses, not a VLM's.")
    if "oracle" in backends:
        notes.append("vlm = oracle: logs recorded before the stand-in; the oracle answered from "
                     "simulator ground truth; its success rate is not a VLM's.")
    disagreeing = verdicts_differing(rows)
    if disagreeing:
        notes.append(f"warning: {disagreeing} of {len(rows)} episodes: the recorder's logged "
                     "success/SPL differs from eval's, which judges again from the log "
                     "(columns success_logged, spl_logged, verdict_differs); the table holds "
                     "eval's.")
    if "delta_theta_deg" in rows:
        notes.append("discrete steps: delta_theta "
                     + ", ".join(f"{v:g}" for v in sorted(rows["delta_theta_deg"].dropna().unique()))
                     + " deg, 0.25 m per forward step.")
    return notes


def verdicts_differing(rows: pd.DataFrame) -> int:
    """How many rows' recomputed success or SPL differs from the recorder's verdict."""
    if "verdict_differs" not in rows:
        return 0
    # None (nothing to compare) and NaN (a row without the column) are no disagreement
    return sum(1 for v in rows["verdict_differs"] if v is not None and v == v and bool(v))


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


def sweep_summary(table: pd.DataFrame) -> pd.DataFrame:
    """A ``doraemon sweep`` table's means per setting (``overrides``), with its log count."""
    numeric = [c for c in table.columns if c not in ("log", "overrides")
               and pd.api.types.is_numeric_dtype(table[c])]
    summary = table.groupby("overrides")[numeric].mean().reset_index()
    summary.insert(1, "logs", table.groupby("overrides")["log"].nunique().to_numpy())
    return summary
