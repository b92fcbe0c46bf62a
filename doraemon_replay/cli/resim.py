"""Re-simulate a sim log in closed loop: rebuild its house, run the episode again in MuJoCo
with VLM answers from the log's cache, and write the new log flat into --out.

Example:

    doraemon resim logs/house3_ep000_seed2276155542799778241.mcap --out resim/
    doraemon resim LOG --out resim/ --set stuck.window=5 --vlm-cache fallback --vlm standin
    doraemon resim logs/*.mcap --out resim/ --executor ray --ray-address 10.0.0.5:6379

With no overrides the new log matches the old one in every decision. On a
cache miss it stops with the miss (--vlm-cache replay, the default) or asks
the backend named by --vlm (--vlm-cache fallback). A robot log is refused
(exit 3): there is no house to rebuild. With many logs, one task each
(--workers, --executor); a log that fails is reported and the others finish.
"""

from __future__ import annotations

import argparse
from typing import Any

from tqdm import tqdm

from doraemon_replay.cli.common import (
    add_debug_flag,
    add_executor_flags,
    add_vlm_flags,
    executor_from,
    positive_int,
)
from doraemon_replay.cli.printable import shown
from doraemon_replay.errors import DoraemonError, InputError


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("logs", nargs="+", metavar="LOG")
    p.add_argument("--out", required=True, metavar="DIR")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--force", action="store_true")
    add_vlm_flags(p, default_cache="replay", cache_choices=("replay", "fallback"))
    p.add_argument("--workers", type=positive_int, default=1, metavar="K")
    add_executor_flags(p)
    add_debug_flag(p)


def _one(job: tuple[str, str, dict[str, Any]]) -> dict[str, Any]:
    from recorders.resim import resim

    log, out, kwargs = job
    path, result = resim(log, out, **kwargs)  # a DoraemonError travels back raised
    return {"log": log, "path": str(path), "success": result.success, "spl": result.spl,
            "steps": result.steps, "stop_reason": result.stop_reason}


def _files(job: tuple[str, str, dict[str, Any]]) -> Any:
    from doraemon_replay.runtime.executor_ray import Files

    return Files(reads=(job[0],), writes=job[1], force=bool(job[2]["force"]))


def run(args: argparse.Namespace) -> int:
    from doraemon_replay.config import Config, apply_overrides
    from doraemon_replay.runtime.executor import each

    vlm = args.vlm if args.vlm_cache == "fallback" else None
    kwargs = dict(overrides=args.overrides, cache_mode=args.vlm_cache, vlm=vlm,
                  vlm_model=args.vlm_model, vlm_base_url=args.vlm_base_url, force=args.force)
    rpm = apply_overrides(Config(), args.overrides).vlm.requests_per_minute
    jobs = [(log, args.out, kwargs) for log in args.logs]
    results: list[dict[str, Any] | DoraemonError] = [{}] * len(jobs)
    ex = executor_from(args, files=_files, requests_per_minute=rpm)
    with tqdm(total=len(jobs), desc="resim", unit="log", disable=len(jobs) < 2) as bar:
        for i, res in each(ex, _one, jobs):
            results[i] = res
            bar.update(1)
    failures = [r for r in results if isinstance(r, DoraemonError)]
    for (log, _, _), r in zip(jobs, results, strict=True):
        if isinstance(r, DoraemonError):
            if len(jobs) > 1:
                print(shown(f"{log}: error: {r}"))
            continue
        spl = "-" if r["spl"] is None else f"{r['spl']:.2f}"
        print(shown(f"resimulated {r['log']}: success={r['success']} spl={spl} "
                    f"steps={r['steps']} {r['stop_reason']} -> {r['path']}"))
    if len(failures) == 1 and len(jobs) == 1:
        raise failures[0]  # the worker's own error, exit code and all
    if failures:
        raise _Failed(f"{len(failures)} of {len(jobs)} logs failed; first: {failures[0]}",
                      max(f.exit_code for f in failures))
    return 0


class _Failed(InputError):
    def __init__(self, message: str, code: int) -> None:
        super().__init__(message)
        self.exit_code = code
