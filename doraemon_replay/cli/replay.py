"""Strict replay: re-run the agent against logs; exit 1 at the first divergent step.

Example:

    doraemon replay logs/*.mcap                                   # CI: every decision compared
    doraemon replay logs/*.mcap --report replay.json --workers 2
    doraemon replay goldens/*.mcap --junit replay-junit.xml --format github   # CI reporters
    doraemon replay logs/a.mcap --tolerance 1e-9                  # floats within 1e-9

Strict replay serves every VLM request from the log's /doraemon/vlm stream
and every embedding from /doraemon/embedding (no model is loaded) and
compares candidates, prompts (by cache key), the chosen action, memory,
retrieval, stuck metrics, escapes, precision mode and stop votes, floats
exactly unless --tolerance. --junit writes one JUnit test case per log
(GitLab, Jenkins and GitHub's test reporters read it); --format github prints
a GitHub Actions ::error annotation per diverged or unreadable log. Exit 0
when every log matched, 1 when one diverged, 3 when one could not be read.

A what-if is `doraemon whatif LOG --set KEY=VALUE`, an agent pass over a
robot's run `doraemon agent-pass LOG --out NEW.mcap`; their old spellings
(`replay --set`, `replay --agent-pass`) still work for one release, with a
notice on standard error.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from typing import Any

from tqdm import tqdm

from doraemon_replay.cli.common import (
    add_debug_flag,
    add_executor_flags,
    distinct_paths,
    executor_from,
    float_in,
    positive_int,
    reads_first,
)
from doraemon_replay.cli.printable import shown
from doraemon_replay.errors import EXIT_CHECK_FAILED, EXIT_INPUT, DoraemonError, UsageError
from doraemon_replay.files.outputs import atomic_output, check_output, write_bytes


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("logs", nargs="+", metavar="LOG")
    p.add_argument("--tolerance", type=float_in(0.0), default=0.0, metavar="ABS",
                   help="compare floats within this absolute tolerance (default: exactly)")
    p.add_argument("--report", default=None, metavar="JSON", help="write the full comparison")
    p.add_argument("--junit", default=None, metavar="XML",
                   help="write a JUnit report, one test case per log")
    p.add_argument("--format", dest="output_format", default="text", choices=["text", "github"],
                   help="'github' prints ::error annotations for GitHub Actions")
    p.add_argument("--workers", type=positive_int, default=1, metavar="K")
    p.add_argument("--force", action="store_true", help="overwrite existing --report and --junit files")
    # The old spellings of `whatif` and `agent-pass`, kept for one release (not in --help).
    hidden = argparse.SUPPRESS
    p.add_argument("--set", dest="overrides", action="append", default=[], help=hidden)
    p.add_argument("--agent-pass", action="store_true", help=hidden)
    p.add_argument("--out", default=None, help=hidden)
    p.add_argument("--task", default=None, help=hidden)
    p.add_argument("--vlm", default=None, choices=["standin", "oracle", "gemini", "openai"],
                   help=hidden)
    p.add_argument("--vlm-model", default=None, help=hidden)
    p.add_argument("--vlm-base-url", default=None, help=hidden)
    p.add_argument("--vlm-cache", default="record", choices=["record"], help=hidden)
    add_executor_flags(p)
    add_debug_flag(p)


def strict_job(job: tuple[str, float]) -> dict[str, Any]:
    """One log's strict replay, as a worker runs it (a DoraemonError travels back raised)."""
    from doraemon_replay.replay.strict import replay_log

    path, tol = job
    start = time.perf_counter()
    report = replay_log(path, tolerance=tol)
    out = report.to_dict()
    out["seconds"] = time.perf_counter() - start  # the JUnit case's time: wall clock on purpose
    out["text"] = report.first.describe() if report.first else ""
    out["classname"] = report.classname
    return out


def _classname(path: str) -> str:
    from doraemon_replay.log.reader import EpisodeLog
    from doraemon_replay.replay.ci_output import classname_of

    try:
        with EpisodeLog(path) as log:
            return str(classname_of(log.metadata))
    except DoraemonError:
        return "unreadable"


def run(args: argparse.Namespace) -> int:
    from doraemon_replay.replay.ci_output import github_annotation, write_junit
    from doraemon_replay.runtime.executor import each

    if args.overrides or args.agent_pass:
        return _old_spelling(args)
    if args.tolerance < 0:
        raise UsageError("--tolerance must be >= 0")
    for flag, value, verbs in (("--out", args.out, "'doraemon agent-pass'"),
                               ("--task", args.task, "'doraemon agent-pass'"),
                               ("--vlm", args.vlm, "'doraemon whatif' and 'doraemon agent-pass'")):
        if value is not None:
            raise UsageError(f"strict replay takes no {flag} (every answer comes from the log); "
                             f"{flag} belongs to {verbs}")
    args.logs = distinct_paths(args.logs)
    # Refused before any work: an output that is an input, exists (without --force), or
    # cannot be written. The JUnit file is an output like any other (a CI job that re-runs
    # in one workspace passes --force, or writes a fresh path).
    for target, flag in ((args.report, "--report"), (args.junit, "--junit")):
        if target:
            check_output(target, force=args.force, inputs=args.logs, flag=flag, atomic=True)
    jobs = [(p, args.tolerance) for p in args.logs]
    results: list[dict[str, Any] | None] = [None] * len(jobs)
    with tqdm(total=len(jobs), desc="replay", unit="log", disable=len(jobs) < 2) as bar:
        for i, res in each(executor_from(args, files=reads_first), strict_job, jobs):
            results[i] = _unreadable(jobs[i][0], res) if isinstance(res, DoraemonError) else res
            bar.update(1)
    done = [r for r in results if r is not None]
    unreadable = [r for r in done if "unreadable" in r]
    for r in unreadable:
        tqdm.write(shown(f"{r['log']}: unreadable: {r['unreadable']}"), file=sys.stderr)
        if args.output_format == "github":
            print(github_annotation(r))
    for r in done:
        if "unreadable" in r:
            continue
        if r["ok"]:
            print(shown(f"{r['log']}: all {r['steps']} steps match"))
        elif args.output_format == "github":
            print(github_annotation(r))
        else:
            print(f"{shown(r['log'])}: DIVERGED at " + "\n".join(map(shown, r["text"].splitlines())))
    if args.tolerance:
        print(f"(floats compared within {args.tolerance} absolute; prompts and keys exactly)")
    if args.report:
        # The report is the same whatever ran it (local or Ray): no wall-clock times in it
        # (the JUnit file keeps each case's time, as test reporters expect).
        report = [{k: v for k, v in r.items() if k != "seconds"} for r in done]
        write_bytes(args.report, (json.dumps(report, indent=1, sort_keys=True, default=str)
                                  + "\n").encode(), force=args.force, inputs=args.logs,
                    flag="--report")
    if args.junit:
        with atomic_output(args.junit, force=args.force, inputs=args.logs, flag="--junit") as part:
            write_junit(done, part)
    diverged = [r for r in done if "ok" in r and not r["ok"]]
    matched = [r for r in done if r.get("ok")]
    if len(done) > 1:
        print(f"{len(matched)} matched, {len(diverged)} diverged, {len(unreadable)} unreadable")
    if diverged:
        return EXIT_CHECK_FAILED
    return EXIT_INPUT if unreadable else 0


def _unreadable(path: str, exc: DoraemonError) -> dict[str, Any]:
    """The report row of a log whose replay raised (the worker's error, carried back)."""
    return {"log": path, "unreadable": str(exc), "seconds": 0.0, "classname": _classname(path)}


def _old_spelling(args: argparse.Namespace) -> int:
    """``replay --set`` and ``replay --agent-pass``: one notice, then the verb they became."""
    if args.junit or args.output_format != "text":
        raise UsageError("--junit and --format github report strict replay; drop --set and "
                         "--agent-pass")
    if args.agent_pass:
        print("note: 'doraemon replay --agent-pass' is now 'doraemon agent-pass LOG --out NEW' "
              "(the old spelling goes in the next release)", file=sys.stderr)
        from doraemon_replay.cli import agent_pass

        if len(args.logs) != 1 or not args.out:
            raise UsageError("--agent-pass takes one LOG and --out NEW.mcap")
        args.log = args.logs[0]
        return agent_pass.run(args)
    print("note: 'doraemon replay --set' is now 'doraemon whatif LOG --set KEY=VALUE' "
          "(the old spelling goes in the next release)", file=sys.stderr)
    from doraemon_replay.cli import whatif

    return whatif.run(args)
