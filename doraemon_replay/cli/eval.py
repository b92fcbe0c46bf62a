"""Evaluate logs (or sweep tables): one row per episode, a summary like the paper's tables,
Parquet / CSV / JSON output and plots.

Example:

    doraemon eval logs/*.mcap
    doraemon eval logs/*.mcap --out results.parquet --csv results.csv --plots plots/
    doraemon eval logs/*.mcap --by preset --json > rows.json
    doraemon eval sweep.parquet                      # a table from `doraemon sweep`
    doraemon eval ablation/*.mcap --by vlm_backend,ablation.dorsal_stream --action-changes
    doraemon eval goat/*.mcap --subgoals subgoals.parquet   # GOAT: one row per subgoal
    doraemon eval logs/*.mcap --set success.distance=1.0 --set aori.grid=0.2  # metric what-if

Columns with stable names: success, spl, path_length, geodesic_distance,
steps, discrete_steps, aori_paper, aori_position, log, plus source,
house_seed, episode, target, vlm_backend (standin:<profile> for the stand-in),
vlm_model, embedder, config_hash, ablation flags, vlm_injected_<kind> (the
stand-in's injected errors per kind) and one column per config key that any
log overrides, named by its dotted key (ablation.dorsal_stream,
retrieval.top_k), so --by turns a record --grid folder into an ablation
table. A value that does not apply is null. Unreadable logs are
listed and skipped; the command exits 3 only if nothing could be read (or on
any unreadable log with --strict). Every table names its AORI variants.
Episodes stopped before their end (interrupted: Ctrl-C during record) are left
out of the table and of SR/SPL, and the command says how many;
--include-interrupted counts them.

GOAT logs: the episode row's success and spl are the means over its subgoals;
--subgoals FILE writes one row per subgoal (log, subgoal, kind, goal, success,
spl, steps, path_length, geodesic_distance, retrieval_followed_rate, ...; an
ObjectNav log gives one category row) and prints SR and SPL per goal kind (the
paper's Table 1(b) shape) and the retrieval figures per subgoal index.

Success and SPL are judged again from each log (the stop, the final pose, the
house spec's goal instances, the geodesic distance from the start pose and the
stop frame's visible objects), by the simulator's rule; the recorder's verdict
is kept beside them (success_logged, spl_logged), and verdict_differs marks a
row where the two disagree, counted in a warning under the summary. A log
without its house spec (a robot's) keeps the recorder's verdict, and one
without a goal null.

--set KEY=VALUE changes a metric setting over each log's own config, without
recording again: the success rule (success.distance, success.mode,
success.viewpoint_radius, success.min_visible_pixels), the AORI grids and
thresholds (aori.*), the stuck window, rule and threshold (stuck.*) and the
step conversion (steps.delta_theta_deg, steps.forward_step). It is validated
like every --set (docs/config-ranges.md); a key that changes the agent is
refused (that is `doraemon whatif`). Each set key is a column named by it.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
from pathlib import Path
from typing import Any

from tqdm import tqdm

from doraemon_replay.cli.common import (
    add_debug_flag,
    add_executor_flags,
    distinct_paths,
    executor_from,
    positive_int,
)
from doraemon_replay.cli.printable import shown
from doraemon_replay.config import Config, metric_overrides
from doraemon_replay.errors import DoraemonError, InputError
from doraemon_replay.files.outputs import (
    atomic_output,
    check_output,
    check_outputs,
    make_folder,
    output_error,
    publish,
)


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
    p.add_argument("--include-interrupted", action="store_true",
                   help="count episodes stopped before their end (Ctrl-C) in the table and "
                        "SR/SPL; by default they are left out, and how many is said")
    p.add_argument("--action-changes", action="store_true",
                   help="also count, per setting, the episodes whose actions (and Exec prompts) "
                        "differ from the baseline setting's run of the same episode")
    p.add_argument("--subgoals", default=None, metavar="PARQUET",
                   help="write the per-subgoal table (GOAT) and print the summary per goal kind")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="judge with a metric setting over each log's own config, e.g. --set "
                        "success.distance=1.0 (repeatable; the keys of success.*, aori.*, "
                        "stuck.*, steps.*); each is a column named by its key, so --by "
                        "success.distance works")
    p.add_argument("--workers", type=positive_int, default=1, metavar="K")
    p.add_argument("--force", action="store_true",
                   help="overwrite --out / --csv files and existing figures in --plots")
    add_executor_flags(p)
    add_debug_flag(p)


def _one(job: tuple[str, bool, tuple[str, ...]]) -> dict[str, Any]:
    from evaluators.logs import evaluate_row

    path, paper, overrides = job
    # a DoraemonError travels back raised
    row, res, meta = evaluate_row(path, paper_aori=paper, overrides=overrides)
    return {"path": path, "row": row, "result": res, "meta": meta}


def _clean(value: Any) -> Any:
    if isinstance(value, float) and value != value:
        return None
    return value


def run(args: argparse.Namespace) -> int:
    import pandas as pd

    from doraemon_replay.cli.common import reads_first
    from doraemon_replay.runtime.executor import each
    from evaluators.logs import fill_setting_columns
    from evaluators.table import differences, format_summary, summarise, table_notes

    for target, flag in ((args.out, "--out"), (args.csv, "--csv"), (args.subgoals, "--subgoals")):
        if target:
            check_output(target, force=args.force, inputs=args.inputs, flag=flag, atomic=True)
    overrides = tuple(args.overrides)
    metric_overrides(Config(), overrides)  # a bad --set is refused before any log is read
    say = (lambda *a: print(*a, file=sys.stderr)) if args.json else print
    by = [c.strip() for c in args.by.split(",") if c.strip()]
    tables = [p for p in args.inputs if p.endswith(".parquet")]
    logs = distinct_paths([p for p in args.inputs if not p.endswith(".parquet")])
    for t in tables:
        _sweep_summary(t, say)
    if not logs:
        return 0
    jobs = [(p, not args.no_paper_aori, overrides) for p in logs]
    done: list[dict[str, Any]] = [{}] * len(jobs)
    with tqdm(total=len(jobs), desc="eval", unit="log", disable=len(jobs) < 3,
              file=sys.stderr) as bar:
        for i, res in each(executor_from(args, files=reads_first), _one, jobs):
            done[i] = ({"path": jobs[i][0], "error": str(res)} if isinstance(res, DoraemonError)
                       else res)
            bar.update(1)
    bad = [d for d in done if "error" in d]
    good = [d for d in done if "row" in d]
    for d in bad:
        print(shown(f"skipped {d['path']}: {d['error']}"), file=sys.stderr)
    if not good:
        raise InputError(f"none of the {len(jobs)} logs could be read"
                         + (f"; {bad[0]['error']}" if len(bad) == 1 else ""))
    # An interrupted episode is not a failure of the agent: counted, it would bias SR and SPL.
    stopped = [d for d in good if d["row"].get("stop_reason") == "interrupted"]
    if stopped and not args.include_interrupted:
        good = [d for d in good if d["row"].get("stop_reason") != "interrupted"]
        print(f"left out {len(stopped)} interrupted episode(s), stopped before their end (e.g. "
              f"{stopped[0]['path']}); --include-interrupted counts them", file=sys.stderr)
        if not good:
            raise InputError(f"all {len(stopped)} readable logs are of interrupted episodes: "
                             "record them again, or pass --include-interrupted")
    rows = pd.DataFrame([d["row"] for d in good])
    rows = fill_setting_columns(rows, [d["path"] for d in good])
    if args.json:
        records = [{k: _clean(v) for k, v in r.items()} for r in rows.to_dict(orient="records")]
        print(json.dumps(records, indent=1, default=str))
    if args.out:
        with atomic_output(args.out, force=args.force, inputs=args.inputs) as part:
            rows.to_parquet(part, index=False)
    if args.csv:
        with atomic_output(args.csv, force=args.force, inputs=args.inputs, flag="--csv") as part:
            rows.to_csv(part, index=False)
    notes = table_notes(rows)
    summary = summarise(rows, by)
    say(format_summary(summary, differences(rows, by), notes))
    if args.subgoals:
        _subgoal_summary([d["path"] for d in good], args.subgoals, say, force=args.force,
                         inputs=args.inputs, overrides=overrides)
    if args.action_changes:
        from evaluators.changes import action_changes, format_changes

        say(format_changes(action_changes([d["path"] for d in good])))
    if args.plots:
        from evaluators import plots

        out = make_folder(args.plots)
        # Logs that share a base name (a/run.mcap, b/run.mcap) get figures of their own.
        names = [f"{n}.mcap" for n in plots.figure_names([d["path"] for d in good])]
        figures = [*(out / f"{kind}_{Path(n).stem}.png" for n in names
                     for kind in ("trajectory", "series")), out / "groups.png"]
        # Refused before drawing anything: no figure is half replaced.
        check_outputs(figures, force=args.force, inputs=args.inputs, flag="--plots")
        try:
            staging = Path(tempfile.mkdtemp(prefix=".plots-", dir=out))
        except OSError as exc:
            raise output_error(out, exc) from None
        try:
            for d, name in zip(good, names, strict=True):
                plots.trajectory(staging, name, {**d["result"], "success": d["row"]["success"]},
                                 d["meta"].house, d["meta"].goal_ids)
                plots.series(staging, name, d["result"], d["meta"].stuck_threshold)
            plots.group_bars(staging, summary, by)
            for fig in figures:
                publish(staging / fig.name, fig)
        except OSError as exc:
            raise output_error(out, exc) from None
        finally:
            shutil.rmtree(staging, ignore_errors=True)
        say(shown(f"wrote {len(figures)} figures to {out}"))
    for target, label in ((args.out, "table"), (args.csv, "CSV")):
        if target:
            say(shown(f"wrote the {label} ({len(rows)} rows) to {target}"))
    if bad and args.strict:
        raise InputError(f"{len(bad)} of {len(jobs)} logs could not be read (--strict)")
    return 0


def _subgoal_summary(paths: list[str], out: str, say: Any, *, force: bool,
                     inputs: list[str], overrides: tuple[str, ...] = ()) -> None:
    from evaluators.subgoals import by_subgoal_index, kind_summary, subgoal_table
    from evaluators.table import verdicts_differing

    table = subgoal_table(paths, overrides)
    disagreeing = verdicts_differing(table)
    if disagreeing:
        say(f"warning: {disagreeing} of {len(table)} subgoals: the recorder's logged "
            "success/SPL differs from eval's (column verdict_differs)")
    with atomic_output(out, force=force, inputs=inputs, flag="--subgoals") as part:
        table.to_parquet(part, index=False)
    fmt = {"float_format": lambda v: f"{v:.1f}", "na_rep": "-", "index": False}
    say("per goal kind (SR and SPL over subgoals; GOAT's success: an instance goal only at "
        "that instance):")
    say(kind_summary(table).to_string(**fmt))
    say("per subgoal index:")
    say(by_subgoal_index(table).to_string(**fmt))
    say(f"wrote the subgoal table ({len(table)} rows) to {out}")


def _sweep_summary(path: str, say: Any) -> None:
    import pandas as pd

    try:
        table = pd.read_parquet(path)
    except (OSError, ValueError) as exc:
        raise InputError(f"{path}: not a readable Parquet table ({exc})") from None
    if "overrides" not in table.columns:
        raise InputError(f"{path}: not a sweep table (no 'overrides' column); evaluate logs instead")
    from evaluators.table import sweep_summary

    summary = sweep_summary(table)
    say(f"sweep {path}: {table['log'].nunique()} logs x {len(summary)} settings (means per setting)")
    say(summary.to_string(index=False, float_format=lambda v: f"{v:.3f}", na_rep="-"))
