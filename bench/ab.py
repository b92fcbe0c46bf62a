"""Two checkouts timed side by side on the same logs, rounds interleaved: ``doraemon replay``
or ``doraemon eval`` as the bench times them (marginal cost per step of 100 logs over 5,
best of the rounds), each against the plain read in the same round.

These machines' speed swings up to 2x within minutes, so a figure from one ``make bench``
cannot be compared with one from another; two checkouts measured in one interleaved run can.

Example:

    git worktree add /tmp/old <commit>
    .venv/bin/python bench/ab.py replay /tmp/old . --rounds 4
    .venv/bin/python bench/ab.py eval /tmp/old . --rounds 4
    .venv/bin/python bench/ab.py replay /tmp/old . --rounds 4 --own-logs   # each its own logs
"""

from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.common import marginal_ms
from bench.workload import DEPTH, RGB, Workload, plain_read_fresh, record_workload


def _call(checkout: Path, verb: str, paths: Sequence[Path]) -> tuple[float, float]:
    """(wall, CPU) seconds of one ``doraemon VERB`` call run from ``checkout``'s code."""
    import time

    env = {**os.environ, "PYTHONPATH": str(checkout)}
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    res = subprocess.run([sys.executable, "-m", "doraemon_replay.cli.main", verb,
                          *map(str, paths)], capture_output=True, text=True, env=env,
                         cwd=checkout)  # the checkout's own package first on the path
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if res.returncode != 0:
        raise SystemExit(f"{checkout}: doraemon {verb} exited {res.returncode}: "
                         f"{(res.stderr or res.stdout).strip()[-300:]}")
    return wall, (after.ru_utime + after.ru_stime) - (before.ru_utime + before.ru_stime)


def compare(verb: str, checkouts: Sequence[Path], works: dict[Path, Workload],
            rounds: int) -> list[str]:
    """One line per checkout: marginal wall and CPU ms a step, and the wall ratio to the
    plain read (RGB + depth for replay, depth alone for eval) of its logs in the same rounds."""
    runs: dict[Path, list[list[float]]] = {c: [[], [], [], []] for c in checkouts}
    reads: dict[Path, list[float]] = {c: [] for c in checkouts}
    for _ in range(rounds):
        for c in checkouts:
            work = works[c]
            small, large = _call(c, verb, work.logs), _call(c, verb, work.many)
            for k, v in enumerate((small[0], large[0], small[1], large[1])):
                runs[c][k].append(v)
            if c is checkouts[0] or works[c] is not works[checkouts[0]]:
                wall, _cpu = plain_read_fresh(work.many,
                                              [DEPTH] if verb == "eval" else [RGB, DEPTH])
                reads[c].append(wall / work.steps_many * 1000)
    lines = []
    for c in checkouts:
        work = works[c]
        read = min(reads[c] or reads[checkouts[0]])
        w1, w2, c1, c2 = runs[c]
        extra = work.steps_many - work.steps
        wall_ms, cpu_ms = marginal_ms(w1, w2, extra), marginal_ms(c1, c2, extra)
        lines.append(f"{c}: {verb} {wall_ms:.3f} ms/step ({wall_ms / read:.2f}x the read of "
                     f"its logs, {read:.3f} ms/step), CPU {cpu_ms:.3f} ms/step, "
                     f"{steps_per_s(wall_ms):.0f} steps/s")
    return lines


def steps_per_s(ms: float) -> float:
    return 1000.0 / ms if ms > 0 else float("inf")


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("verb", choices=("replay", "eval"))
    p.add_argument("checkouts", nargs="+", type=Path, metavar="CHECKOUT")
    p.add_argument("--rounds", type=int, default=4)
    p.add_argument("--own-logs", action="store_true",
                   help="each checkout records the workload with its own code and is timed on "
                        "those logs (a strict replay of another version's logs may diverge; a "
                        "change of the log's encoding is timed on the encoding it writes)")
    args = p.parse_args(argv)
    checkouts = [c.resolve() for c in args.checkouts]
    for c in checkouts:
        if not (c / "doraemon_replay" / "__init__.py").is_file():
            p.error(f"{c} is not a doraemon-replay checkout")
    if args.own_logs:
        works = {c: record_workload(c) for c in checkouts}
    else:
        work = record_workload()  # recorded by this checkout's code, read by every checkout's
        works = dict.fromkeys(checkouts, work)
    try:
        print("\n".join(compare(args.verb, checkouts, works, max(1, args.rounds))))
    finally:
        for w in {id(w): w for w in works.values()}.values():
            w.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
