"""``doraemon record --task goat``: GOAT lifelong episodes, one log each, flat in --out."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from tqdm import tqdm

from doraemon_replay.config import Config
from doraemon_replay.errors import UsageError
from doraemon_replay.world.goat import MAX_SUBGOALS, MIN_SUBGOALS


def run_goat(args: argparse.Namespace, configs: list[Config], seeds: list[int], out: Path) -> int:
    from doraemon_replay.cli.record import job_options, planned_jobs, run_jobs
    from recorders.goat_record import GoatJob, planned_goat_path, record_goat_episode, subgoal_line

    if args.subgoals is not None and not MIN_SUBGOALS <= args.subgoals <= MAX_SUBGOALS:
        raise UsageError(f"--subgoals must be {MIN_SUBGOALS} to {MAX_SUBGOALS}, "
                         f"got {args.subgoals}")
    for config in configs:
        g = config.goat
        if g.max_steps_per_subgoal < 1 or g.max_steps < 1:
            raise UsageError(f"goat.max_steps_per_subgoal and goat.max_steps must be at least 1, "
                             f"got {g.max_steps_per_subgoal} and {g.max_steps}")
    jobs = planned_jobs(args, configs, seeds, lambda config, seed, index: GoatJob(
        seed, index, str(out), config.to_dict(), **job_options(args),
        subgoals=args.subgoals if args.subgoals is not None else config.goat.subgoals),
        planned_goat_path)
    note = " (stand-in, not a VLM)" if args.vlm == "standin" else ""

    def say(res: dict[str, Any]) -> None:
        tqdm.write(f"house {res['house_seed']} GOAT episode {res['index']:>3}: "
                   f"SR {100 * res['success_rate']:.0f}% SPL {100 * res['spl']:.1f}% "
                   f"steps={res['steps']} {res['stop_reason']} -> {res['path']}{note}")
        for sub in res["subgoals"]:
            tqdm.write(subgoal_line(sub))

    run_jobs(args, configs, record_goat_episode, jobs, say, what="GOAT episodes")
    return 0
