"""Record episodes of a house to MCAP logs, one file per episode, flat in --out.

Example:

    doraemon record --house-seed 3 --episodes 5 --vlm oracle --out logs/
    doraemon record --house-seed 3 --episodes 20 --workers 2 --out logs/ --set retrieval.top_k=12
    GEMINI_API_KEY=... doraemon record --house-seed 3 --episodes 2 --vlm gemini --out logs/

Files are named house<S>_ep<NNN>_seed<episode seed>.mcap. Each is written as
NAME.mcap.partial from the first step and renamed when the episode ends (an
interrupted one too, marked so), so a failed or killed recorder leaves only the
.partial (`doraemon doctor FILE.partial --recover OUT` salvages it) and a re-run
records that episode again. An existing log is never overwritten without
--force: it is skipped, and the skip is reported. Runs sharing one --out folder
each claim their episodes (NAME.mcap.claim), so none records another's; the
claim of a process that is gone is taken over. The
files are the same whatever --workers is. With --vlm oracle the answers come
from the simulator's ground truth and every log says so.
"""

from __future__ import annotations

import argparse
from typing import Any

from tqdm import tqdm

from doraemon_replay.cli.common import (
    add_config_flags,
    add_debug_flag,
    add_executor_flags,
    add_vlm_flags,
    config_from,
    executor_from,
    non_negative_int,
    positive_int,
)
from doraemon_replay.errors import InputError
from doraemon_replay.outputs import make_folder


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--house-seed", type=non_negative_int, required=True, metavar="S")
    p.add_argument("--episodes", type=positive_int, default=1, metavar="N")
    p.add_argument("--first-episode", type=non_negative_int, default=0, metavar="I",
                   help="index of the first episode (default 0)")
    p.add_argument("--out", required=True, metavar="DIR", help="folder for the logs (created)")
    p.add_argument("--max-steps", type=positive_int, default=None, metavar="N",
                   help="steps per episode (default: sim.max_steps, 40)")
    p.add_argument("--workers", type=positive_int, default=1, metavar="K")
    p.add_argument("--force", action="store_true", help="overwrite existing logs")
    p.add_argument("--timing", action="store_true",
                   help="also write wall-clock timings to /doraemon/timing (off: byte-identical logs)")
    p.add_argument("--embedder", default="minilm", choices=["minilm", "clip"])
    add_vlm_flags(p, default_cache="record", cache_choices=("record", "off"))
    add_config_flags(p)
    add_executor_flags(p)
    add_debug_flag(p)


def run(args: argparse.Namespace) -> int:
    from recorders.sim_record import RecordJob, planned_path, record_episode

    overrides = list(args.overrides)
    if args.max_steps is not None:
        overrides.append(f"sim.max_steps={args.max_steps}")
    args.overrides = overrides
    config = config_from(args)
    out = make_folder(args.out)
    jobs = []
    for index in range(args.first_episode, args.first_episode + args.episodes):
        job = RecordJob(args.house_seed, index, str(out), config.to_dict(), vlm=args.vlm,
                        vlm_model=args.vlm_model, vlm_base_url=args.vlm_base_url,
                        cache_mode=args.vlm_cache, embedder=args.embedder, overwrite=args.force,
                        timing=args.timing)
        path = planned_path(job)
        if path.exists() and not args.force:
            print(f"skip {path}: it exists (pass --force to overwrite it)")
            continue
        jobs.append(job)
    failures = []
    note = " (oracle stand-in, not a VLM)" if args.vlm == "oracle" else ""
    with tqdm(total=len(jobs), desc="record", unit="ep") as bar:
        ex = executor_from(args, files=_files, requests_per_minute=config.vlm.requests_per_minute)
        for _, res in ex.run(record_episode, jobs):
            bar.update(1)
            if "skipped" in res:
                tqdm.write(f"skip {res['skipped']}")
                continue
            if "error" in res:
                failures.append(res)
                tqdm.write(f"episode {res['index']}: error: {res['error']}")
                continue
            spl = "-" if res["spl"] is None else f"{res['spl']:.2f}"
            tqdm.write(f"episode {res['index']:>3} {res['target']:<11} success={res['success']!s:<5}"
                       f" spl={spl} steps={res['steps']:>2} {res['stop_reason']:<10}"
                       f" -> {res['path']}{note}")
    if failures:
        worst = max(f["exit_code"] for f in failures)
        raise _Failed(f"{len(failures)} of {len(jobs)} episodes failed; first: "
                      f"{failures[0]['error']}", worst)
    return 0


def _files(job: Any) -> Any:
    from doraemon_replay.executor_ray import Files

    return Files(writes=job.out_dir, force=job.overwrite)


class _Failed(InputError):
    def __init__(self, message: str, code: int) -> None:
        super().__init__(message)
        self.exit_code = code
