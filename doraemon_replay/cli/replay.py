"""Re-run the agent against logs: strict replay (exit 1 at the first divergent step), or a
what-if with --set along the logged trajectory.

Example:

    doraemon replay logs/*.mcap                                   # CI: every decision compared
    doraemon replay logs/*.mcap --report replay.json --workers 2
    doraemon replay logs/a.mcap --set retrieval.top_k=12 --set stuck.window=5   # what-if

Strict replay serves every VLM request from the log's /doraemon/vlm stream
and every embedding from /doraemon/embedding (no model is loaded) and
compares candidates, prompts (by cache key), the chosen action, memory,
retrieval, stuck metrics, escapes, precision mode and stop votes, floats
exactly unless --tolerance. With --set it re-evaluates instead and exits 0.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from tqdm import tqdm

from doraemon_replay.cli.common import (
    add_debug_flag,
    add_executor_flags,
    add_vlm_flags,
    executor_from,
    positive_int,
)
from doraemon_replay.errors import EXIT_CHECK_FAILED, EXIT_INPUT, DoraemonError, UsageError


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("logs", nargs="+", metavar="LOG")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="what-if: re-evaluate with this override (repeatable); exits 0")
    p.add_argument("--tolerance", type=float, default=0.0, metavar="ABS",
                   help="compare floats within this absolute tolerance (default: exactly)")
    p.add_argument("--report", default=None, metavar="JSON", help="write the full comparison")
    p.add_argument("--workers", type=positive_int, default=1, metavar="K")
    p.add_argument("--agent-pass", action="store_true",
                   help="run the dorsal stream and the stuck detector along a robot's recorded "
                        "path (needs --out); see also --task and --vlm")
    p.add_argument("--out", default=None, metavar="LOG", help="with --agent-pass: the new log")
    p.add_argument("--task", default=None, metavar="CATEGORY",
                   help="with --agent-pass: the target the memory serves")
    p.add_argument("--force", action="store_true")
    add_vlm_flags(p, default_cache="record", cache_choices=("record",))
    add_executor_flags(p)
    add_debug_flag(p)


def _strict(job: tuple[str, float]) -> dict[str, Any]:
    from doraemon_replay.replay.strict import replay_log

    path, tol = job
    try:
        report = replay_log(path, tolerance=tol)
    except DoraemonError as exc:
        return {"log": path, "unreadable": str(exc)}
    out = report.to_dict()
    out["text"] = report.first.describe() if report.first else ""
    return out


def _whatif(job: tuple[str, list[str]]) -> dict[str, Any]:
    from doraemon_replay.replay.whatif import whatif_log

    path, overrides = job
    try:
        report = whatif_log(path, overrides)
    except DoraemonError as exc:
        return {"log": path, "unreadable": str(exc)}
    return {"log": path, "lines": report.lines(), "row": report.row()}


def run(args: argparse.Namespace) -> int:
    from doraemon_replay.config import Config, apply_overrides

    if args.tolerance < 0:
        raise UsageError("--tolerance must be >= 0")
    if args.agent_pass:
        return _agent_pass(args)
    if args.overrides:
        apply_overrides(Config(), args.overrides)  # refuse a bad key before reading any log
    jobs: list[Any]
    if args.overrides:
        jobs = [(p, list(args.overrides)) for p in args.logs]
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
        tqdm.write(f"{r['log']}: unreadable: {r['unreadable']}")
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
            else:
                print(f"{r['log']}: DIVERGED at {r['text']}")
        if args.tolerance:
            print(f"(floats compared within {args.tolerance} absolute; prompts and keys exactly)")
    if args.report:
        Path(args.report).write_text(json.dumps(done, indent=1, sort_keys=True, default=str) + "\n")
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
    job = (args.logs[0], str(out.parent), out.name, dict(task=args.task, vlm=args.vlm,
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
