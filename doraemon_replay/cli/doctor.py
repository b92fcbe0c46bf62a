"""Check logs and salvage damaged ones.

Example:

    doraemon doctor logs/house3_ep000_seed2276155542799778241.mcap
    doraemon doctor crashed.mcap --recover salvaged.mcap

Verdict exit codes: 0 healthy, 1 damaged or interrupted (a whole log of an
episode stopped before its end: record it again), 3 not a log of ours (random
bytes, a ROS 2 bag) or a schema version this toolkit cannot read. --recover writes a new valid log marked
"recovered" from every step completed before the damage; the input is never
touched, and doctor then accepts the output, noting what it lacks.
"""

from __future__ import annotations

import argparse
import sys

from doraemon_replay.cli.common import add_debug_flag
from doraemon_replay.cli.printable import shown
from doraemon_replay.errors import UsageError


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("logs", nargs="+", metavar="LOG")
    p.add_argument("--recover", default=None, metavar="OUT",
                   help="write what can be salvaged from LOG into the new log OUT")
    p.add_argument("--force", action="store_true", help="overwrite an existing --recover file")
    p.add_argument("--json", action="store_true", help="print verdicts as JSON lines")
    add_debug_flag(p)


def run(args: argparse.Namespace) -> int:
    from doraemon_replay.log.doctor import check, dumps, recover

    if args.recover:
        if len(args.logs) != 1:
            raise UsageError("--recover takes exactly one LOG")
        steps, lacks = recover(args.logs[0], args.recover, force=args.force)
        print(shown(f"recovered {steps} steps from {args.logs[0]} into {args.recover}"
                    + (f" (lacks: {', '.join(lacks)})" if lacks else "")))
        verdict = check(args.recover)
        print("\n".join(map(shown, verdict.lines())))
        # recover publishes only a log this doctor accepts (an interrupted episode stays so)
        return 0
    worst = 0
    for path in args.logs:
        verdict = check(path)
        # A file that is no log of ours is an input error: on standard error, as errors are.
        stream = sys.stderr if verdict.exit_code == 3 and not args.json else sys.stdout
        print(dumps(verdict) if args.json else "\n".join(map(shown, verdict.lines())), file=stream)
        worst = max(worst, verdict.exit_code)
    return worst
