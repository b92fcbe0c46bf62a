"""Show logs in Rerun: what the agent saw, remembered and decided.

Example:

    doraemon view logs/house3_ep000_seed2276155542799778241.mcap           # opens the viewer
    doraemon view logs/*.mcap --save episodes.rrd                           # headless
    doraemon view LOG --replay --save replay.rrd                            # divergent steps marked
    doraemon view LOG --set stuck.window=5 --save whatif.rrd                # logged vs what-if
    doraemon view --compare A.mcap B.mcap --save ab.rrd                     # side by side

Without a display, pass --save (Rerun's own spelling) and open the file with
`rerun FILE.rrd` elsewhere. A robot log (no house spec, perhaps no images)
still shows its trajectory, poses and whatever else it holds.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from doraemon_replay.cli.common import add_debug_flag
from doraemon_replay.errors import InputError, UsageError
from doraemon_replay.outputs import check_output


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("logs", nargs="*", metavar="LOG")
    p.add_argument("--save", default=None, metavar="RRD", help="write an .rrd instead of spawning")
    p.add_argument("--replay", action="store_true", help="run the strict replay; mark divergences")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="run a what-if and show it beside the logged decisions")
    p.add_argument("--compare", nargs=2, default=None, metavar=("A", "B"),
                   help="two logs side by side, the steps where their decisions differ marked")
    p.add_argument("--force", action="store_true", help="overwrite the --save file")
    add_debug_flag(p)


def run(args: argparse.Namespace) -> int:
    from doraemon_replay.viz.rerun_view import build, rerun

    rerun()  # the viz extra must be there before anything else happens
    logs = [Path(p) for p in (args.compare or args.logs)]
    if not logs:
        raise UsageError("name at least one LOG (or --compare A B)")
    for p in logs:
        if not p.exists():
            raise InputError(f"{p}: no such file")
    save = Path(args.save) if args.save else None
    if save is not None:
        check_output(save, force=args.force, inputs=logs, flag="--save")
    if save is None and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        raise UsageError("no display to open the viewer on; pass --save FILE.rrd and open it "
                         "with 'rerun FILE.rrd' where there is one")
    marks: dict[str, dict[int, str]] = {}
    whatif = {}
    if args.replay:
        from doraemon_replay.replay.strict import replay_log

        for p in logs:
            report = replay_log(p, keep_going=True)
            marks[str(p)] = {s["step"]: "diverged: " + s["divergence"]["field"]
                             for s in report.per_step if not s["ok"]}
            print(f"{p.name}: " + ("all steps match" if report.ok else
                                   f"{len(marks[str(p)])} divergent steps, first "
                                   f"{report.first.describe().splitlines()[0]}"))
    if args.overrides:
        from doraemon_replay.replay.whatif import whatif_log

        for p in logs:
            report = whatif_log(p, args.overrides)
            whatif[str(p)] = report.decisions
            print("\n".join(report.lines()))
    if args.compare:
        marks[str(logs[1])] = _compare_marks(logs[0], logs[1])
    written = build(logs, save=save, spawn=save is None, marks=marks, whatif=whatif,
                    compare=bool(args.compare))
    for w in written:
        print(f"wrote {w} ({w.stat().st_size // 1024} KiB); open it with: rerun {w}")
    return 0


def _compare_marks(a: Path, b: Path) -> dict[int, str]:
    from doraemon_replay.log.reader import EpisodeLog
    from doraemon_replay.replay.compare import first_difference

    with EpisodeLog(a) as la, EpisodeLog(b) as lb:
        sa = {s["step"]: s.get("decision") or s for s in la.steps()}
        sb = {s["step"]: s.get("decision") or s for s in lb.steps()}
    out = {}
    for k in sorted(set(sa) | set(sb)):
        d = first_difference(sa.get(k), sb.get(k))
        if d is not None:
            out[k] = f"A and B differ: {d.path}"
    return out
