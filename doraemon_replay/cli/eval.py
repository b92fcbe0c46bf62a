"""Evaluate logs (or sweep tables): one row per episode, a summary like the paper's tables,
Parquet / CSV / JSON output and plots.

Example:

    doraemon eval logs/*.mcap
    doraemon eval logs/*.mcap --out results.parquet --csv results.csv --plots plots/
    doraemon eval logs/*.mcap --by preset --json > rows.json
    doraemon eval sweep.parquet                      # a table from `doraemon sweep`

Columns with stable names: success, spl, path_length, geodesic_distance,
steps, discrete_steps, aori_paper, aori_position, log, plus source,
house_seed, episode, target, vlm_backend, vlm_model, embedder, config_hash
and ablation flags. A value that does not apply is null. Unreadable logs are
listed and skipped; the command exits 3 only if nothing could be read (or on
any unreadable log with --strict). Every table names its AORI variants.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from tqdm import tqdm

from doraemon_replay.cli.common import add_debug_flag, add_executor_flags, executor_from, positive_int
from doraemon_replay.errors import DoraemonError, InputError

AORI_NOTE = ("AORI paper: the paper's variant over the camera's visible region (grid {grid} m, "
             "explore threshold {thr}); AORI position: the authors' code's variant (grid "
             "{pgrid} m, disk {prad} m around the position). Lower is better.")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("inputs", nargs="+", metavar="LOG", help="logs (.mcap) or sweep tables (.parquet)")
    p.add_argument("--out", default=None, metavar="PARQUET", help="write the per-episode table")
    p.add_argument("--csv", default=None, metavar="FILE", help="also write it as CSV")
    p.add_argument("--json", action="store_true",
                   help="print the per-episode rows as a JSON list on standard output, nothing else")
    p.add_argument("--by", default="vlm_backend,config_hash", metavar="KEY[,KEY]",
                   help="group the summary by these columns (default: vlm_backend,config_hash)")
    p.add_argument("--plots", default=None, metavar="DIR", help="write PNG figures, flat in DIR")
    p.add_argument("--no-paper-aori", action="store_true",
                   help="skip the paper AORI (it decodes every depth image)")
    p.add_argument("--strict", action="store_true", help="exit 3 on any unreadable log")
    p.add_argument("--workers", type=positive_int, default=1, metavar="K")
    p.add_argument("--force", action="store_true", help="overwrite --out / --csv files")
    add_executor_flags(p)
    add_debug_flag(p)


def _one(job: tuple[str, bool]) -> dict[str, Any]:
    from evaluators.logs import evaluate_row

    path, paper = job
    try:
        row, res, meta = evaluate_row(path, paper_aori=paper)
    except DoraemonError as exc:
        return {"path": path, "error": str(exc)}
    return {"path": path, "row": row, "result": res, "meta": meta}


def _clean(value: Any) -> Any:
    if isinstance(value, float) and value != value:
        return None
    return value


def run(args: argparse.Namespace) -> int:
    import pandas as pd

    from doraemon_replay.cli.replay import reads_first
    from doraemon_replay.config import Config
    from evaluators.table import differences, format_summary, summarise

    for target in (args.out, args.csv):
        if target and Path(target).exists() and not args.force:
            raise InputError(f"{target} exists; pass --force to overwrite it")
    say = (lambda *a: print(*a, file=sys.stderr)) if args.json else print
    by = [c.strip() for c in args.by.split(",") if c.strip()]
    tables = [p for p in args.inputs if p.endswith(".parquet")]
    logs = [p for p in args.inputs if not p.endswith(".parquet")]
    for t in tables:
        _sweep_summary(t, say)
    if not logs:
        return 0
    jobs = [(p, not args.no_paper_aori) for p in logs]
    done: list[dict[str, Any]] = [{}] * len(jobs)
    with tqdm(total=len(jobs), desc="eval", unit="log", disable=len(jobs) < 3,
              file=sys.stderr) as bar:
        for i, res in executor_from(args, files=reads_first).run(_one, jobs):
            done[i] = res
            bar.update(1)
    bad = [d for d in done if "error" in d]
    good = [d for d in done if "row" in d]
    for d in bad:
        say(f"skipped {d['path']}: {d['error']}")
    if not good:
        raise InputError(f"none of the {len(jobs)} logs could be read")
    rows = pd.DataFrame([d["row"] for d in good])
    if args.json:
        records = [{k: _clean(v) for k, v in r.items()} for r in rows.to_dict(orient="records")]
        print(json.dumps(records, indent=1, default=str))
    if args.out:
        rows.to_parquet(args.out, index=False)
    if args.csv:
        rows.to_csv(args.csv, index=False)
    cfg = Config()
    a = cfg.aori
    notes = [AORI_NOTE.format(grid=a.grid, thr=a.explore_threshold, pgrid=a.position_grid,
                              prad=a.position_radius)]
    if (rows["vlm_backend"] == "oracle").any():
        notes.append("vlm = oracle: the stand-in answers from simulator ground truth; its success "
                     "rate is not a VLM's.")
    notes.append("discrete steps: delta_theta "
                 + ", ".join(f"{v:g}" for v in sorted(rows["delta_theta_deg"].unique()))
                 + " deg, 0.25 m per forward step.")
    summary = summarise(rows, by)
    say(format_summary(summary, differences(rows, by), notes))
    if args.plots:
        from evaluators import plots

        out = Path(args.plots)
        out.mkdir(parents=True, exist_ok=True)
        written = 0
        for d in good:
            name = Path(d["path"]).name
            plots.trajectory(out, name, {**d["result"], "success": d["row"]["success"]},
                             d["meta"]["house"], d["meta"]["goal_ids"])
            plots.series(out, name, d["result"], d["meta"]["stuck_threshold"])
            written += 2
        plots.group_bars(out, summary, by)
        say(f"wrote {written + 1} figures to {out}")
    for target, label in ((args.out, "table"), (args.csv, "CSV")):
        if target:
            say(f"wrote the {label} ({len(rows)} rows) to {target}")
    if bad and args.strict:
        raise InputError(f"{len(bad)} of {len(jobs)} logs could not be read (--strict)")
    return 0


def _sweep_summary(path: str, say: Any) -> None:
    import pandas as pd

    try:
        table = pd.read_parquet(path)
    except (OSError, ValueError) as exc:
        raise InputError(f"{path}: not a readable Parquet table ({exc})") from None
    if "overrides" not in table.columns:
        raise InputError(f"{path}: not a sweep table (no 'overrides' column); evaluate logs instead")
    numeric = [c for c in table.columns if c not in ("log", "overrides")
               and pd.api.types.is_numeric_dtype(table[c])]
    summary = table.groupby("overrides")[numeric].mean().reset_index()
    summary.insert(1, "logs", table.groupby("overrides")["log"].nunique().to_numpy())
    say(f"sweep {path}: {table['log'].nunique()} logs x {len(summary)} settings (means per setting)")
    say(summary.to_string(index=False, float_format=lambda v: f"{v:.3f}", na_rep="-"))
