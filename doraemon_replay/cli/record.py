"""Record episodes of a house to MCAP logs, one file per episode, flat in --out.

Example:

    doraemon record --house-seed 3 --episodes 5 --vlm standin --out logs/
    doraemon record --house-seed 3 --episodes 20 --workers 2 --out logs/ --set retrieval.top_k=12
    doraemon record --house-seeds 20-29 --episodes 2 --out ablation/ \\
        --grid ablation.dorsal_stream=true,false --grid ablation.code_vlm=true,false
    GEMINI_API_KEY=... doraemon record --house-seed 3 --episodes 2 --vlm gemini --out logs/
    doraemon record --task goat --subgoals 6 --house-seed 3 --episodes 2 --out goat/

Files are named house<S>_ep<NNN>_seed<episode seed>.mcap, with _cfg<digest>
before the extension when the config differs from its preset (so the settings
of a --grid never collide); GOAT lifelong episodes (--task goat, --subgoals
goals each) are house<S>_goat<NNN>_seed<seed>.mcap, and every rule below holds
for both task kinds. Each is written as
NAME.mcap.partial from the first step and renamed when the episode ends, so a
failed or killed recorder leaves only the .partial (`doraemon doctor
FILE.partial --recover OUT` salvages it) and a re-run records that episode
again. An episode interrupted by Ctrl-C (or SIGTERM) is finished, marked
interrupted, as NAME.interrupted.mcap (NAME.interrupted-2.mcap, ... beside an
earlier one): it is kept, eval leaves it out unless --include-interrupted, and a
re-run records NAME.mcap (an interrupted log an older toolkit wrote as NAME.mcap
is moved to that name first). An existing log is never overwritten without
--force: it is skipped, and the skip is reported. Runs sharing one --out folder
each claim their episodes (NAME.mcap.claim), so none records another's; the
claim of a process that is gone is taken over. The
files are the same whatever --workers is. The default --vlm standin answers
from each request alone (prompt, images and what a detector sees in them)
with the profile of vlm.standin.profile (perfect or noisy); every log and
table says so.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

from tqdm import tqdm

from doraemon_replay.cli.common import (
    add_config_flags,
    add_debug_flag,
    add_executor_flags,
    add_vlm_flags,
    config_from,
    executor_from,
    positive_int,
    seed_int,
)
from doraemon_replay.cli.printable import shown
from doraemon_replay.errors import DoraemonError, InputError, UsageError
from doraemon_replay.files.outputs import make_folder
from doraemon_replay.runtime import interrupts
from doraemon_replay.runtime.executor import each
from recorders.task import RecordJob, Skipped

if TYPE_CHECKING:
    from doraemon_replay.config import Config

# NAME.interrupted.mcap, NAME.interrupted-2.mcap, ... (doraemon_replay.log.interrupted).
INTERRUPTED_GLOB = "*.interrupted*.mcap"

# The task kinds of recorders.sim_record.TASK_KINDS (named here without importing the sim).
TASKS = ("objectnav", "goat")


def house_seeds(text: str) -> list[int]:
    """``3``, ``0-19`` or ``0,4,10-12`` -> sorted distinct seeds."""
    seeds: set[int] = set()
    for part in text.split(","):
        lo, sep, hi = part.strip().partition("-")
        try:
            a = seed_int(lo)
            b = seed_int(hi) if sep else a
        except argparse.ArgumentTypeError:
            raise argparse.ArgumentTypeError(f"expected seeds like 3, 0-19 or 0,4,10-12, got "
                                             f"{text!r}") from None
        if b < a:
            raise argparse.ArgumentTypeError(f"empty seed range {part.strip()!r}")
        if b - a > 100_000:
            raise argparse.ArgumentTypeError(f"seed range {part.strip()!r} is too large")
        seeds.update(range(a, b + 1))
    return sorted(seeds)


def add_arguments(p: argparse.ArgumentParser) -> None:
    seeds = p.add_mutually_exclusive_group(required=True)
    seeds.add_argument("--house-seed", type=seed_int, metavar="S")
    seeds.add_argument("--house-seeds", type=house_seeds, metavar="LIST",
                       help="several houses: 0-19 or 0,4,10-12")
    p.add_argument("--episodes", type=positive_int, default=1, metavar="N")
    p.add_argument("--first-episode", type=seed_int, default=0, metavar="I",
                   help="index of the first episode (default 0)")
    p.add_argument("--out", required=True, metavar="DIR", help="folder for the logs (created)")
    p.add_argument("--max-steps", type=positive_int, default=None, metavar="N",
                   help="steps per episode (default: sim.max_steps, 40; with --task goat: "
                        "goat.max_steps, 240)")
    p.add_argument("--workers", type=positive_int, default=1, metavar="K")
    p.add_argument("--force", action="store_true", help="overwrite existing logs")
    p.add_argument("--timing", action="store_true",
                   help="also write wall-clock timings to /doraemon/timing (off: byte-identical logs)")
    p.add_argument("--embedder", default="minilm", choices=["minilm", "clip"])
    p.add_argument("--task", choices=TASKS, default="objectnav",
                   help="goat: lifelong episodes of --subgoals mixed goals (category, language, "
                        "image), named house<S>_goat<NNN>_...")
    p.add_argument("--subgoals", type=positive_int, default=None, metavar="N",
                   help="subgoals per GOAT episode, 1-10 (default: goat.subgoals, 6)")
    p.add_argument("--grid", action="append", default=[], metavar="KEY=V1,V2,...",
                   help="record every combination of these settings (repeatable), each on top "
                        "of --set; logs of different settings get different names")
    add_vlm_flags(p, default_cache="record", cache_choices=("record", "off"))
    add_config_flags(p)
    add_executor_flags(p)
    add_debug_flag(p)


def run(args: argparse.Namespace) -> int:
    from doraemon_replay.cli.sweep import settings
    from doraemon_replay.world.goat import MAX_SUBGOALS, MIN_SUBGOALS
    from recorders.sim_record import planned_path, record_episode

    if args.subgoals is not None and args.task != "goat":
        raise UsageError("--subgoals goes with --task goat")
    steps_key = "goat.max_steps" if args.task == "goat" else "sim.max_steps"
    shorthands = {"--subgoals": (args.subgoals, "goat.subgoals"),
                  "--max-steps": (args.max_steps, steps_key)}
    for flag, item in [("--set", o) for o in args.overrides] + [("--grid", g) for g in args.grid]:
        key = item.partition("=")[0].strip()
        if args.task != "goat" and key.startswith("goat."):
            # It would change only the log's name: the same ObjectNav episode again under
            # another _cfg<digest> (twice over for a --grid of it).
            raise UsageError(f"{flag} {key} is a GOAT setting and changes nothing in an "
                             "ObjectNav episode: add --task goat or drop it")
        for short, (value, same) in shorthands.items():
            if value is not None and key == same:
                # One of the two would be dropped without a word (a --grid wins, a --set loses).
                raise UsageError(f"{short} and {flag} {key} set the same value: give one")
    if args.subgoals is not None and not MIN_SUBGOALS <= args.subgoals <= MAX_SUBGOALS:
        raise UsageError(f"--subgoals must be {MIN_SUBGOALS} to {MAX_SUBGOALS}, "
                         f"got {args.subgoals}")
    last = args.first_episode + args.episodes - 1
    if last >= 2**63:
        raise UsageError(f"--first-episode {args.first_episode} with --episodes {args.episodes} "
                         f"reaches episode index {last}; the last index must be below 2**63 "
                         "(logs hold int64): lower either")
    base = list(args.overrides)
    if args.max_steps is not None:
        # A GOAT episode's steps are goat.max_steps (sim.max_steps bounds an ObjectNav one only).
        base.append(f"{steps_key}={args.max_steps}")
    if args.subgoals is not None:
        # In the config, so the log's config says how many subgoals its episode has and a
        # different count gets a different name (_cfg<digest>) instead of an existing log's.
        base.append(f"goat.subgoals={args.subgoals}")
    configs = []
    for setting in settings(args.grid):
        args.overrides = base + setting
        configs.append(config_from(args))
    if args.task == "goat":
        for config in configs:
            g = config.goat
            if g.max_steps_per_subgoal < 1 or g.max_steps < 1:
                raise UsageError(f"goat.max_steps_per_subgoal and goat.max_steps must be at "
                                 f"least 1, got {g.max_steps_per_subgoal} and {g.max_steps}")
    out = make_folder(args.out)
    seeds = args.house_seeds if args.house_seeds is not None else [args.house_seed]
    jobs = planned_jobs(args, configs, seeds, lambda config, seed, index: RecordJob(
        seed, index, str(out), config.to_dict(), **job_options(args)), planned_path)
    note = " (stand-in, not a VLM)" if args.vlm == "standin" else ""
    failures: list[tuple[RecordJob, DoraemonError]] = []
    kept_before = set(out.glob(INTERRUPTED_GLOB))
    try:
        with tqdm(total=len(jobs), desc="record", unit="ep") as bar:
            ex = executor_from(args, files=_files,
                               requests_per_minute=configs[-1].vlm.requests_per_minute)
            for i, res in each(ex, record_episode, jobs):
                bar.update(1)
                if isinstance(res, DoraemonError):
                    failures.append((jobs[i], res))
                    tqdm.write(shown(f"{_episode(jobs[i])}: error: {res}"))
                elif isinstance(res, Skipped):
                    tqdm.write(shown(f"skip {res.reason}"))
                else:
                    for line in res.lines(note):
                        tqdm.write(shown(line))
    except BaseException as exc:
        # The episode in progress was finished under an interrupted name: say where it is and
        # what a re-run does, before main's one "interrupted" line (a Ctrl-C that ctypes
        # wrapped included).
        if not interrupts.is_interrupt(exc):
            raise
        for kept in sorted(set(out.glob(INTERRUPTED_GLOB)) - kept_before):
            print(shown(f"kept the interrupted episode as {kept} (eval leaves it out unless "
                        "--include-interrupted); re-run this command to record it again"),
                  file=sys.stderr)
        raise
    if failures:
        worst = max(f.exit_code for _, f in failures)
        what = "GOAT episodes" if args.task == "goat" else "episodes"
        job, first = failures[0]
        raise _Failed(f"{len(failures)} of {len(jobs)} {what} failed; first, "
                      f"{_episode(job)}: {first}", worst)
    return 0


def job_options(args: argparse.Namespace) -> dict[str, Any]:
    """The recording options every job takes from the command line (task kind, VLM, embedder,
    force, timing); --subgoals and --max-steps reach the job through its config."""
    return {"vlm": args.vlm, "vlm_model": args.vlm_model, "vlm_base_url": args.vlm_base_url,
            "cache_mode": args.vlm_cache, "embedder": args.embedder, "overwrite": args.force,
            "timing": args.timing, "task": args.task}


def planned_jobs(args: argparse.Namespace, configs: list[Config], seeds: list[int],
                 make_job: Callable[[Config, int, int], RecordJob],
                 planned: Callable[[RecordJob], Path]) -> list[RecordJob]:
    """A job for every (config, house, episode), less those whose log exists (without
    --force), each named on standard output. An existing log of an interrupted episode does
    not count: it is moved to its interrupted name and the episode recorded again."""
    from doraemon_replay.log.interrupted import is_interrupted_log, move_aside

    jobs = []
    for config in configs:
        for seed in seeds:
            for index in range(args.first_episode, args.first_episode + args.episodes):
                job = make_job(config, seed, index)
                path = planned(job)
                if path.exists() and not args.force:
                    if not is_interrupted_log(path):
                        print(shown(f"skip {path}: it exists (pass --force to overwrite it)"))
                        continue
                    # An interrupted episode (published under the final name by an older
                    # toolkit) is kept under an interrupted name and recorded again.
                    kept = move_aside(path)
                    print(shown(f"{path} is an interrupted episode: kept as {kept.name}, "
                                "recording it again"))
                jobs.append(job)
    return jobs


def _episode(job: RecordJob) -> str:
    """How the CLI names a job in its lines: which house, which episode."""
    return f"house {job.house_seed} episode {job.index}"


def _files(job: Any) -> Any:
    from doraemon_replay.runtime.executor_ray import Files

    return Files(writes=job.out_dir, force=job.overwrite)


class _Failed(InputError):
    def __init__(self, message: str, code: int) -> None:
        super().__init__(message)
        self.exit_code = code
