"""Show logs in Rerun: what the agent saw, remembered and decided.

Example:

    doraemon view logs/house3_ep000_seed2276155542799778241.mcap           # opens the viewer
    doraemon view logs/*.mcap --save episodes.rrd                           # headless
    doraemon view LOG --replay --save replay.rrd                            # divergent steps marked
    doraemon view LOG --set stuck.window=5 --save whatif.rrd                # logged vs what-if
    doraemon view --compare A.mcap B.mcap --save ab.rrd                     # side by side
    doraemon view LOG --web --port 9090                                     # headless: a URL

Without a display, pass --save (Rerun's own spelling) and open the file with
`rerun FILE.rrd` elsewhere, or --web: the web viewer is served on 127.0.0.1
(page on --port, data on --grpc-port, default the next one) until Ctrl-C;
the URL and an SSH tunnel line for both ports are printed. A robot log (no
house spec, perhaps no images) still shows its trajectory, poses and
whatever else it holds. A GOAT log also shows its subgoal boundaries on the
timeline, each subgoal's goal text and goal image, and the memory nodes
retrieved for each subgoal on the map (``doraemon_replay/viz/goals.py``).
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path
from typing import Any

from doraemon_replay.cli.common import add_debug_flag
from doraemon_replay.cli.printable import shown
from doraemon_replay.errors import InputError, UsageError
from doraemon_replay.files.inputs import check_input
from doraemon_replay.files.outputs import check_outputs

DEFAULT_PORT = 9090  # Rerun's own default for its web viewer


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("logs", nargs="*", metavar="LOG")
    p.add_argument("--save", default=None, metavar="RRD", help="write an .rrd instead of spawning")
    p.add_argument("--replay", action="store_true", help="run the strict replay; mark divergences")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="run a what-if and show it beside the logged decisions")
    p.add_argument("--compare", nargs=2, default=None, metavar=("A", "B"),
                   help="two logs side by side, the steps where their decisions differ marked")
    p.add_argument("--force", action="store_true", help="overwrite the --save file")
    p.add_argument("--web", action="store_true",
                   help="serve Rerun's web viewer on 127.0.0.1 until Ctrl-C (headless machines)")
    p.add_argument("--port", type=int, default=None, metavar="N",
                   help="with --web: the viewer page's HTTP port (default 9090)")
    p.add_argument("--grpc-port", type=int, default=None, metavar="M",
                   help="with --web: the data (gRPC) port (default N+1)")
    add_debug_flag(p)


def run(args: argparse.Namespace) -> int:
    from doraemon_replay.viz.rerun_view import build, recordings_of, rerun, save_targets

    rerun()  # the viz extra must be there before anything else happens
    logs = [Path(p) for p in (args.compare or args.logs)]
    if not logs:
        raise UsageError("name at least one LOG (or --compare A B)")
    for p in logs:
        check_input(p)
    save = Path(args.save) if args.save else None
    if save is not None:  # every file it will write (SAVE_0, SAVE_1, ... for several logs)
        targets = save_targets(save, len(recordings_of(logs, compare=bool(args.compare))))
        check_outputs(targets, force=args.force, inputs=logs, flag="--save", atomic=True)
    if not args.web and (args.port is not None or args.grpc_port is not None):
        raise UsageError("--port and --grpc-port go with --web (serving the web viewer)")
    if args.web:
        from doraemon_replay.viz.web import check_free

        check_free(_port(args), "--port")  # before the work of building the recording
        check_free(_grpc_port(args), "--grpc-port")
    elif save is None and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        raise UsageError("no display to open the viewer on; pass --save FILE.rrd and open it "
                         "with 'rerun FILE.rrd' where there is one, or --web to get a URL")
    marks: dict[str, dict[int, str]] = {}
    whatif = {}
    if args.replay:
        from doraemon_replay.replay.strict import divergence_marks, replay_log

        for p in logs:
            report = replay_log(p, keep_going=True)
            marks[str(p)] = divergence_marks(report)
            first = report.first.describe().splitlines()[0] if report.first else ""
            print(shown(p.name) + ": " + ("all steps match" if report.ok else
                                   f"{len(marks[str(p)])} divergent steps, first {first}"))
    if args.overrides:
        from doraemon_replay.replay.whatif import whatif_log

        for p in logs:
            changed = whatif_log(p, args.overrides)
            whatif[str(p)] = changed.decisions
            print("\n".join(changed.lines()))
    if args.compare:
        marks[str(logs[1])] = _compare_marks(logs[0], logs[1])
    if args.web:
        return _web(args, logs, save, marks, whatif)
    written = build(logs, save=save, spawn=save is None, marks=marks, whatif=whatif,
                    compare=bool(args.compare), force=args.force)
    for w in written:
        print(shown(f"wrote {w} ({w.stat().st_size // 1024} KiB); open it with: rerun {w}"))
    return 0


def _port(args: argparse.Namespace) -> int:
    return int(args.port) if args.port is not None else DEFAULT_PORT


def _grpc_port(args: argparse.Namespace) -> int:
    return int(args.grpc_port) if args.grpc_port is not None else _port(args) + 1


def _web(args: argparse.Namespace, logs: list[Path], save: Path | None,
         marks: dict[str, dict[int, str]], whatif: dict[str, Any]) -> int:
    """Build the recording, serve it on 127.0.0.1 and wait for Ctrl-C (exit 130)."""
    import signal
    import tempfile

    from doraemon_replay.viz.rerun_view import build
    from doraemon_replay.viz.web import serving, tunnel_line, viewer_url

    port, grpc_port = _port(args), _grpc_port(args)
    with tempfile.TemporaryDirectory(prefix="doraemon-view-") as tmp:
        target = save if save is not None else Path(tmp) / f"{logs[0].stem}.rrd"
        written = build(logs, save=target, spawn=False, marks=marks, whatif=whatif,
                        compare=bool(args.compare), force=args.force)

        def stop(signum: int, frame: object) -> None:
            raise KeyboardInterrupt

        previous = signal.signal(signal.SIGTERM, stop)  # a service manager's stop, too
        try:
            with serving(written, port=port, grpc_port=grpc_port, quiet=not args.debug) as proc:
                print(f"serving {', '.join(shown(w.name) for w in written)} on 127.0.0.1 "
                      f"(viewer page :{port}, data :{grpc_port})")
                first = min((min(m) for m in marks.values() if m), default=0)
                print(f"open: {viewer_url(port, grpc_port, step=first)}")
                print(f"from another machine, tunnel both ports first: "
                      f"{tunnel_line(port, grpc_port)}")
                print("Ctrl-C stops the server", flush=True)
                code = proc.wait()
        finally:
            signal.signal(signal.SIGTERM, previous)
    raise InputError(f"the rerun web server stopped by itself (exit code {code}); rerun with "
                     "--debug to see its output")


def _compare_marks(a: Path, b: Path) -> dict[int, str]:
    from doraemon_replay.log.reader import EpisodeLog
    from doraemon_replay.replay.compare import first_difference

    with EpisodeLog(a) as la, EpisodeLog(b) as lb:
        # The decision where a step holds one (a recorded log), else the step record itself.
        sa = {s.step: (s.decision or s).to_json() for s in la.steps()}
        sb = {s.step: (s.decision or s).to_json() for s in lb.steps()}
    out = {}
    for k in sorted(set(sa) | set(sb)):
        d = first_difference(sa.get(k), sb.get(k))
        if d is not None:
            out[k] = f"A and B differ: {d.path}"
    return out
