"""Write one self-contained HTML page over many logs: the evaluation, plots, trajectories, divergences.

Example:

    doraemon report ablation/*.mcap --by ablation.dorsal_stream --out report.html
    doraemon report goat/ --out goat.html                     # a folder: its logs
    doraemon report logs/*.mcap replay.json --out ci-report.html   # marks divergent episodes
    doraemon report logs/*.mcap replay-junit.xml results.parquet --out report.html --force
    doraemon report ablation/*.mcap --action-changes --out report.html

Inputs by kind: logs (.mcap, or a folder of them), tables of `eval --out` or
`sweep --out` (.parquet) and replay reports (`replay --report` JSON or
`--junit` XML). The page has the summary table per group with the bootstrap
95% intervals and the differences against the first group (the numbers
`doraemon eval` prints, with its notes on the VLM backend and both AORI
variants), plots as inline SVG, and one sortable, filterable row per episode
with a top-down thumbnail, the replay's first divergent step and the
`doraemon view LOG --web` command to open it. Nothing in the page reaches the
network: every script, style and image is inline. Unreadable logs are listed
in the page and on standard error and skipped; the output is written
atomically and never replaces a file without --force, nor an input.
"""

from __future__ import annotations

import argparse
import sys

from tqdm import tqdm

from doraemon_replay.cli.common import add_debug_flag
from doraemon_replay.files.outputs import atomic_output, check_output


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("inputs", nargs="+", metavar="INPUT",
                   help="logs (.mcap) or folders of them, eval/sweep tables (.parquet), replay "
                        "reports (.json from --report, .xml from --junit)")
    p.add_argument("--out", required=True, metavar="HTML", help="the page to write")
    p.add_argument("--by", default="vlm_backend,config_hash", metavar="KEY[,KEY]",
                   help="group the summary by these columns, as eval does "
                        "(default: vlm_backend,config_hash)")
    p.add_argument("--action-changes", action="store_true",
                   help="also show which episodes' actions differ from the baseline setting's "
                        "run of the same episode, and from which step")
    p.add_argument("--no-paper-aori", action="store_true",
                   help="skip the paper AORI (it decodes every depth image)")
    p.add_argument("--title", default="doraemon report", help="the page's title")
    p.add_argument("--force", action="store_true", help="replace an existing --out file")
    add_debug_flag(p)


def run(args: argparse.Namespace) -> int:
    from evaluators.report import Inputs, build_report

    inputs = Inputs.of(args.inputs)
    named = [*inputs.logs, *inputs.tables, *inputs.replays]
    check_output(args.out, force=args.force, inputs=named, flag="--out")
    by = [c.strip() for c in args.by.split(",") if c.strip()]
    with tqdm(total=len(inputs.logs), desc="report", unit="log", file=sys.stderr,
              disable=len(inputs.logs) < 3) as bar:
        report = build_report(inputs, by=by, action_changes=args.action_changes,
                              paper_aori=not args.no_paper_aori, title=args.title,
                              progress=bar.update)
    for path, why in report.skipped:
        print(f"skipped {path}: {why}", file=sys.stderr)
    with atomic_output(args.out, force=args.force, inputs=named, flag="--out") as part:
        part.write_text(report.html, encoding="utf-8")
    print(f"wrote the report ({report.episodes} episodes, {len(report.html) / 1e6:.2f} MB) "
          f"to {args.out}")
    return 0
