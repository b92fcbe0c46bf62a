"""Run a grid of what-if overrides over many logs and write one Parquet table.

Example:

    doraemon sweep logs/*.mcap --grid retrieval.top_k=4,8,12 --grid stuck.window=5,10 \\
        --out sweep.parquet

One row per log and setting (the columns of a what-if report: retrieval top-1
changes, stuck steps, first stuck step, escapes, precision step, VLM answers
needed, both AORIs); `doraemon eval sweep.parquet` summarises it per setting.
"""

from __future__ import annotations

import argparse
import itertools
import sys
from pathlib import Path
from typing import Any

from tqdm import tqdm

from doraemon_replay.cli.common import add_debug_flag, add_executor_flags, executor_from, positive_int
from doraemon_replay.cli.printable import shown
from doraemon_replay.errors import DoraemonError, InputError, UsageError
from doraemon_replay.files.outputs import atomic_output, check_output


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("logs", nargs="+", metavar="LOG")
    p.add_argument("--grid", action="append", default=[], metavar="KEY=V1,V2,...",
                   help="a config key and the values to try (repeatable; the product is run)")
    p.add_argument("--out", required=True, metavar="PARQUET")
    p.add_argument("--force", action="store_true")
    p.add_argument("--workers", type=positive_int, default=1, metavar="K")
    p.add_argument("--vlm", default=None, choices=["standin", "oracle"],
                   help="answer the requests a setting changes with the stand-in (default: the "
                        "logged answer of the same step and role stands in)")
    add_executor_flags(p)
    add_debug_flag(p)


def settings(grid: list[str]) -> list[list[str]]:
    axes = []
    keys: set[str] = set()
    for item in grid:
        key, sep, values = item.partition("=")
        key = key.strip()
        if not sep or not values or not key:
            raise UsageError(f"--grid {item!r} is not KEY=V1,V2,...")
        # A key twice (or a value twice) would make settings that are one setting: each would
        # write, or skip, the same output.
        if key in keys:
            raise UsageError(f"--grid names {key} twice: give its values once, "
                             f"--grid {key}=V1,V2,...")
        keys.add(key)
        given = [v.strip() for v in values.split(",") if v.strip()]
        if len(set(given)) != len(given):
            raise UsageError(f"--grid {item!r} names a value twice")
        axes.append([f"{key}={v}" for v in given])
    return [list(combo) for combo in itertools.product(*axes)] if axes else [[]]


def _one(job: tuple[str, list[str], str | None]) -> dict[str, Any]:
    """One log under one setting, as a worker runs it (a DoraemonError travels back raised)."""
    from doraemon_replay.replay.whatif import whatif_log

    path, overrides, vlm = job
    return whatif_log(path, overrides, vlm=vlm).row()


def run(args: argparse.Namespace) -> int:
    import pandas as pd

    from doraemon_replay.cli.common import reads_first
    from doraemon_replay.config import Config, apply_overrides
    from doraemon_replay.runtime.executor import each

    combos = settings(args.grid)
    for combo in combos:
        apply_overrides(Config(), combo)
    out = check_output(args.out, force=args.force, inputs=args.logs, atomic=True)
    vlm = "standin" if args.vlm in ("standin", "oracle") else None
    jobs = [(p, combo, vlm) for p in args.logs for combo in combos]
    good: list[dict[str, Any]] = []
    errors: list[str] = []
    with tqdm(total=len(jobs), desc="sweep", unit="run") as bar:
        for i, row in each(executor_from(args, files=reads_first), _one, jobs):
            if isinstance(row, DoraemonError):
                errors.append(str(row))
                tqdm.write(shown(f"{Path(jobs[i][0]).name}: {row}"), file=sys.stderr)
            else:
                good.append(row)
            bar.update(1)
    if not good:  # with one cause, the cause itself (it names the log)
        raise InputError("no log could be swept" + (f": {errors[0]}" if len(set(errors)) == 1
                                                    else ""))
    table = pd.DataFrame(good).sort_values(["log", "overrides"]).reset_index(drop=True)
    for combo in combos:
        for key_value in combo:
            key, _, _ = key_value.partition("=")
            table[key] = [dict(kv.split("=", 1) for kv in o.split()).get(key)
                          for o in table["overrides"]]
    table.attrs["kind"] = "doraemon-sweep"
    with atomic_output(out, force=args.force, inputs=args.logs) as part:
        table.to_parquet(part, index=False)
    print(table.drop(columns=["overrides"]).to_string(index=False, max_colwidth=40))
    print(shown(f"wrote {len(table)} rows ({len(args.logs)} logs x {len(combos)} settings) to {out}"))
    return 0
