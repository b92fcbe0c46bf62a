"""What-if: re-evaluate logs along their logged trajectories under changed parameters.

Example:

    doraemon whatif logs/a.mcap --set retrieval.top_k=12 --set stuck.window=5
    doraemon whatif logs/*.mcap --set retrieval.top_k=4 --vlm standin   # changed requests answered
    doraemon whatif nav2.mcap --set stuck.window=5                      # a robot's run: its poses
    doraemon whatif logs/*.mcap --set stuck.window=5 --report whatif.json --workers 2

Everything that needs no new VLM answer runs again (memory, hierarchy,
retrieval, stuck detection, escapes, precision trigger) and the AORIs come
from the evaluators' measures under the log's config with the overrides. A
request that the change alters gets the logged answer of the same step and
role, or with --vlm standin the stand-in's answer, so changed decisions show;
each log's report says where a new answer was needed. A log without agent
decisions (an imported robot run) gets stuck detection and the position AORI
on its poses. Exit 0, or 3 when no log could be read. (`doraemon replay LOG
--set ...`, the old spelling, still works for one release.)
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from tqdm import tqdm

from doraemon_replay.cli.common import (
    add_debug_flag,
    add_executor_flags,
    distinct_paths,
    executor_from,
    positive_int,
    reads_first,
    vlm_name,
)
from doraemon_replay.cli.printable import shown
from doraemon_replay.errors import EXIT_INPUT, DoraemonError, UsageError
from doraemon_replay.files.outputs import check_output, write_bytes


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("logs", nargs="+", metavar="LOG")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="the changed parameter (repeatable; at least one)")
    p.add_argument("--vlm", default=None, choices=["standin", "oracle"],
                   help="answer the requests the change alters with the stand-in (default: the "
                        "logged answer of the same step and role stands in)")
    p.add_argument("--report", default=None, metavar="JSON",
                   help="write every log's report lines and table row")
    p.add_argument("--force", action="store_true", help="overwrite an existing --report file")
    p.add_argument("--workers", type=positive_int, default=1, metavar="K")
    add_executor_flags(p)
    add_debug_flag(p)


def whatif_job(job: tuple[str, list[str], str | None]) -> dict[str, Any]:
    """One log's what-if, as a worker runs it (a DoraemonError travels back raised)."""
    from doraemon_replay.replay.whatif import whatif_log

    path, overrides, vlm = job
    report = whatif_log(path, overrides, vlm=vlm)
    return {"log": path, "lines": report.lines(), "row": report.row()}


def run(args: argparse.Namespace) -> int:
    from doraemon_replay.config import Config, apply_overrides
    from doraemon_replay.runtime.executor import each

    if not args.overrides:
        raise UsageError("a what-if needs at least one --set KEY=VALUE (a plain replay is "
                         "'doraemon replay LOG')")
    vlm = vlm_name(args)
    if vlm not in (None, "standin"):
        raise UsageError(f"a what-if answers changed requests with --vlm standin only (got "
                         f"{vlm!r}); a live model belongs in 'doraemon resim'")
    logs = distinct_paths(args.logs)
    apply_overrides(Config(), args.overrides)  # refuse a bad key before reading any log
    if args.report:
        check_output(args.report, force=args.force, inputs=logs, flag="--report", atomic=True)
    jobs = [(p, list(args.overrides), vlm) for p in logs]
    results: list[dict[str, Any] | DoraemonError | None] = [None] * len(jobs)
    with tqdm(total=len(jobs), desc="whatif", unit="log", disable=len(jobs) < 2) as bar:
        for i, res in each(executor_from(args, files=reads_first), whatif_job, jobs):
            results[i] = res
            bar.update(1)
    rows: list[dict[str, Any]] = []
    for (path, _, _), done in zip(jobs, results, strict=True):
        if isinstance(done, DoraemonError):
            tqdm.write(shown(f"{path}: unreadable: {done}"), file=sys.stderr)
            rows.append({"log": path, "unreadable": str(done)})
        elif done is not None:
            print("\n".join(map(shown, done["lines"])))
            rows.append(done)
    if args.report:
        write_bytes(args.report, (json.dumps(rows, indent=1, sort_keys=True, default=str)
                                  + "\n").encode(), force=args.force, inputs=logs, flag="--report")
    unreadable = sum(1 for r in rows if "unreadable" in r)
    if len(rows) > 1:
        print(f"{len(rows) - unreadable} re-evaluated, {unreadable} unreadable")
    return EXIT_INPUT if unreadable == len(rows) else 0
