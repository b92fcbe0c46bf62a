"""Re-run the agent against logs: strict replay (exit 1 at the first divergent step), or a
what-if with --set along the logged trajectory.

Example:

    doraemon replay logs/*.mcap                                   # CI: every decision compared
    doraemon replay logs/*.mcap --report replay.json --workers 2
    doraemon replay goldens/*.mcap --junit replay-junit.xml --format github   # CI reporters
    doraemon replay logs/a.mcap --set retrieval.top_k=12 --set stuck.window=5   # what-if
    doraemon replay logs/a.mcap --set retrieval.top_k=4 --vlm standin  # changed requests answered

Strict replay serves every VLM request from the log's /doraemon/vlm stream
and every embedding from /doraemon/embedding (no model is loaded) and
compares candidates, prompts (by cache key), the chosen action, memory,
retrieval, stuck metrics, escapes, precision mode and stop votes, floats
exactly unless --tolerance. With --set it re-evaluates instead and exits 0; a
request that the change alters gets the logged answer of the same step and
role, or with --vlm standin the stand-in's answer, so changed decisions show.
--junit writes one JUnit test case per log (GitLab, Jenkins and GitHub's
test reporters read it); --format github prints a GitHub Actions ::error
annotation per diverged or unreadable log.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

from tqdm import tqdm

from doraemon_replay.cli.common import (
    add_debug_flag,
    add_executor_flags,
    add_vlm_flags,
    distinct_paths,
    executor_from,
    positive_int,
    vlm_name,
)
from doraemon_replay.errors import EXIT_CHECK_FAILED, EXIT_INPUT, DoraemonError, UsageError
from doraemon_replay.outputs import check_output, write_bytes


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("logs", nargs="+", metavar="LOG")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="what-if: re-evaluate with this override (repeatable); exits 0")
    p.add_argument("--tolerance", type=float, default=0.0, metavar="ABS",
                   help="compare floats within this absolute tolerance (default: exactly)")
    p.add_argument("--report", default=None, metavar="JSON", help="write the full comparison")
    p.add_argument("--junit", default=None, metavar="XML",
                   help="strict replay: write a JUnit report, one test case per log")
    p.add_argument("--format", dest="output_format", default="text", choices=["text", "github"],
                   help="strict replay: 'github' prints ::error annotations for GitHub Actions")
    p.add_argument("--workers", type=positive_int, default=1, metavar="K")
    p.add_argument("--agent-pass", action="store_true",
                   help="run the dorsal stream and the stuck detector along a robot's recorded "
                        "path (needs --out); see also --task and --vlm")
    p.add_argument("--out", default=None, metavar="LOG", help="with --agent-pass: the new log")
    p.add_argument("--task", default=None, metavar="CATEGORY",
                   help="with --agent-pass: the target the memory serves")
    p.add_argument("--force", action="store_true",
                   help="overwrite an existing --report or --out file")
    add_vlm_flags(p, default_cache="record", cache_choices=("record",), default_vlm=None)
    add_executor_flags(p)
    add_debug_flag(p)


def _strict(job: tuple[str, float]) -> dict[str, Any]:
    from doraemon_replay.replay.strict import replay_log

    path, tol = job
    start = time.perf_counter()
    try:
        report = replay_log(path, tolerance=tol)
    except DoraemonError as exc:
        return {"log": path, "unreadable": str(exc), "seconds": time.perf_counter() - start,
                "classname": _classname(path)}
    out = report.to_dict()
    out["seconds"] = time.perf_counter() - start  # the JUnit case's time: wall clock on purpose
    out["text"] = report.first.describe() if report.first else ""
    out["classname"] = _classname(path)
    return out


def _classname(path: str) -> str:
    from doraemon_replay.log.reader import EpisodeLog
    from doraemon_replay.replay.ci_output import classname_of

    try:
        with EpisodeLog(path) as log:
            return str(classname_of(log.metadata))
    except DoraemonError:
        return "unreadable"


def _whatif(job: tuple[str, list[str], str | None]) -> dict[str, Any]:
    from doraemon_replay.replay.whatif import whatif_log

    path, overrides, vlm = job
    try:
        report = whatif_log(path, overrides, vlm=vlm)
    except DoraemonError as exc:
        return {"log": path, "unreadable": str(exc)}
    return {"log": path, "lines": report.lines(), "row": report.row()}


def run(args: argparse.Namespace) -> int:
    from doraemon_replay.config import Config, apply_overrides
    from doraemon_replay.replay.ci_output import github_annotation, write_junit

    if args.tolerance < 0:
        raise UsageError("--tolerance must be >= 0")
    if (args.junit or args.output_format != "text") and (args.overrides or args.agent_pass):
        raise UsageError("--junit and --format github report strict replay; drop --set and "
                         "--agent-pass")
    if args.agent_pass:
        return _agent_pass(args)
    args.logs = distinct_paths(args.logs)
    if args.overrides:
        apply_overrides(Config(), args.overrides)  # refuse a bad key before reading any log
    if args.report:
        check_output(args.report, force=args.force, inputs=args.logs, flag="--report")
    jobs: list[Any]
    if args.overrides:
        jobs = [(p, list(args.overrides), vlm_name(args)) for p in args.logs]
        fn: Any = _whatif
    else:
        jobs = [(p, args.tolerance) for p in args.logs]
        fn = _strict
    results: list[dict[str, Any] | None] = [None] * len(jobs)
    with tqdm(total=len(jobs), desc="replay", unit="log", disable=len(jobs) < 2) as bar:
        for i, res in executor_from(args, files=reads_first).run(fn, jobs):
            results[i] = res
            bar.update(1)
    done = [r for r in results if r is not None]
    unreadable = [r for r in done if "unreadable" in r]
    for r in unreadable:
        tqdm.write(f"{r['log']}: unreadable: {r['unreadable']}", file=sys.stderr)
        if args.output_format == "github":
            print(github_annotation(r))
    if args.overrides:
        for r in done:
            if "lines" in r:
                print("\n".join(r["lines"]))
    else:
        for r in done:
            if "unreadable" in r:
                continue
            if r["ok"]:
                print(f"{r['log']}: all {r['steps']} steps match")
            elif args.output_format == "github":
                print(github_annotation(r))
            else:
                print(f"{r['log']}: DIVERGED at {r['text']}")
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
        try:
            Path(args.junit).parent.mkdir(parents=True, exist_ok=True)  # CI: reports/junit.xml
            write_junit(done, args.junit)
        except OSError as exc:
            raise UsageError(f"--junit {args.junit}: cannot write the report ({exc.strerror}); "
                             "choose a writable path") from None
    diverged = [r for r in done if "ok" in r and not r["ok"]]
    matched = [r for r in done if r.get("ok")]
    if len(done) > 1:
        print(f"{len(matched)} matched, {len(diverged)} diverged, {len(unreadable)} unreadable")
    if args.overrides:
        return EXIT_INPUT if len(unreadable) == len(done) else 0
    if diverged:
        return EXIT_CHECK_FAILED
    return EXIT_INPUT if unreadable else 0


def reads_first(job: tuple[Any, ...]) -> Any:
    """The files of a job whose first element is the one log it reads."""
    from doraemon_replay.executor_ray import Files

    return Files(reads=(job[0],))


def _pass_files(job: tuple[Any, ...], force: bool) -> Any:
    from doraemon_replay.executor_ray import Files

    return Files(reads=(job[0],), writes=job[1], force=force)


def _agent_pass_job(job: tuple[str, str, str, dict[str, Any]]) -> dict[str, Any]:
    from doraemon_replay.replay.agent_pass import agent_pass

    log, folder, name, kwargs = job
    res = agent_pass(log, Path(folder) / name, **kwargs)
    return {**res, "out": str(res["out"])}


def _agent_pass(args: argparse.Namespace) -> int:
    if len(args.logs) != 1 or not args.out:
        raise UsageError("--agent-pass takes one LOG and --out NEW.mcap")
    from doraemon_replay.config import Config, apply_overrides

    out = Path(args.out)
    job = (args.logs[0], str(out.parent), out.name, dict(task=args.task,
           vlm=vlm_name(args) or "standin",
           vlm_model=args.vlm_model, vlm_base_url=args.vlm_base_url, overrides=args.overrides,
           force=args.force))
    rpm = apply_overrides(Config(), args.overrides).vlm.requests_per_minute
    ex = executor_from(args, files=lambda j: _pass_files(j, args.force), requests_per_minute=rpm)
    res = next(r for _, r in ex.run(_agent_pass_job, [job]))
    if res["note"]:
        print(f"note: {res['note']}")
    print(f"agent pass over {args.logs[0]}: {res['steps']} steps, {res['nodes']} memory nodes "
          f"(vlm {res['vlm']}) -> {res['out']}")
    return 0
