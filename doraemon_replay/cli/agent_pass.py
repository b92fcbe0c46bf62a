"""Agent pass: DORAEMON's memory and stuck detector along a robot's recorded run, as a new log.

Example:

    doraemon import-ros2 my_bag/ --out run.mcap --on-image --task chair
    doraemon agent-pass run.mcap --out run_memory.mcap                      # the stand-in
    doraemon agent-pass run.mcap --task chair --vlm gemini --out run_memory.mcap
    doraemon agent-pass run.mcap --out run_memory.mcap --set memory.update_interval=2
    doraemon view run_memory.mcap --save run_memory.rrd

The dorsal stream (captions through the chosen VLM, cached in the new log;
embeddings; topological map, hierarchy, retrieval for the task) and the stuck
detector run along the logged path, open loop: nothing is driven. The new
log is one of ours (eval, view, whatif read it); the input is never touched.
--task defaults to the task the log names. (`doraemon replay LOG --agent-pass
--out NEW`, the old spelling, still works for one release.)
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from doraemon_replay.cli.common import (
    add_debug_flag,
    add_executor_flags,
    add_vlm_flags,
    executor_from,
    vlm_name,
)
from doraemon_replay.cli.printable import shown


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("log", metavar="LOG", help="a log of ours (import a ROS 2 bag first)")
    p.add_argument("--out", required=True, metavar="LOG", help="the new log")
    p.add_argument("--task", default=None, metavar="CATEGORY",
                   help="the target the memory serves (default: the log's task)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config value of the log's config (repeatable)")
    p.add_argument("--force", action="store_true", help="overwrite an existing --out file")
    add_vlm_flags(p, default_cache="record", cache_choices=("record",), default_vlm="standin")
    add_executor_flags(p)
    add_debug_flag(p)


def agent_pass_job(job: tuple[str, str, str, dict[str, Any]]) -> dict[str, Any]:
    """The pass over one log, as a worker runs it (a DoraemonError travels back raised)."""
    from doraemon_replay.replay.agent_pass import agent_pass

    log, folder, name, kwargs = job
    res = agent_pass(log, Path(folder) / name, **kwargs)
    return {**res, "out": str(res["out"])}


def _files(job: tuple[Any, ...], force: bool) -> Any:
    from doraemon_replay.runtime.executor_ray import Files

    return Files(reads=(job[0],), writes=job[1], force=force)


def run(args: argparse.Namespace) -> int:
    from doraemon_replay.config import Config, apply_overrides

    out = Path(args.out)
    job = (args.log, str(out.parent), out.name, dict(
        task=args.task, vlm=vlm_name(args) or "standin", vlm_model=args.vlm_model,
        vlm_base_url=args.vlm_base_url, overrides=list(args.overrides), force=args.force))
    rpm = apply_overrides(Config(), args.overrides).vlm.requests_per_minute
    ex = executor_from(args, files=lambda j: _files(j, args.force), requests_per_minute=rpm)
    res = next(r for _, r in ex.run(agent_pass_job, [job]))
    if res["note"]:
        print(shown(f"note: {res['note']}"))
    print(shown(f"agent pass over {args.log}: {res['steps']} steps, {res['nodes']} memory "
                f"nodes (vlm {res['vlm']}) -> {res['out']}"))
    return 0
