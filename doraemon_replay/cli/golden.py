"""Golden logs on purpose: re-record a folder of goldens with today's code, compare, accept.

Example:

    doraemon golden refresh fixtures/golden            # stage new logs, print before/after
    doraemon golden refresh fixtures/golden --accept   # move them in, keep the old as *.old

Each sim golden is re-simulated from its own metadata (house, task, seeds,
config): VLM answers come from the old log's cache and only requests that
changed go to the backend (--vlm-cache fallback semantics; by default the
backend the log names, the stand-in offline). The new logs go to a
staging folder outside DIR (default DIR.refresh beside it), and a table per
log shows steps, success, SPL, both AORIs and the first divergent step.
Nothing in DIR changes until --accept, which moves the staged logs in and
keeps every replaced golden as NAME.mcap.old (.old2, ...). --accept takes
the logs staged by an earlier refresh when DIR has not changed since (what
you reviewed is what goes in); otherwise it refreshes first. It accepts
nothing while a golden cannot be re-recorded. Robot and live
goldens cannot be re-recorded: they are replayed and reported. Exit 1 when
such a golden diverges, 3 when a golden cannot be read or re-recorded.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from doraemon_replay.cli.common import OneLineParser, add_debug_flag, add_vlm_flags
from doraemon_replay.cli.printable import shown
from doraemon_replay.errors import EXIT_CHECK_FAILED, EXIT_INPUT


def add_arguments(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="golden_action", metavar="ACTION", required=True,
                           parser_class=OneLineParser)
    r = sub.add_parser("refresh", help="re-record the goldens into a staging folder and compare",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    r.add_argument("dir", metavar="DIR", help="the folder of golden logs (its *.mcap files)")
    r.add_argument("--accept", action="store_true",
                   help="move the staged logs into DIR, keeping the old ones as *.mcap.old")
    r.add_argument("--staging", default=None, metavar="FOLDER",
                   help="where the new logs go (default: DIR.refresh beside DIR)")
    add_vlm_flags(r, default_cache="fallback", cache_choices=("fallback",))
    r.set_defaults(vlm=None)  # None: each golden's own backend
    add_debug_flag(r)


def run(args: argparse.Namespace) -> int:
    from recorders.golden import default_staging, read_manifest, refresh, staging_is_current

    golden_dir = Path(args.dir)
    staging = Path(args.staging) if args.staging else default_staging(golden_dir)
    if args.accept and staging_is_current(golden_dir, staging):
        manifest = read_manifest(staging) or {}
        print(shown(f"accepting the logs staged in {staging} (DIR unchanged since that refresh):"))
        print(manifest.get("table", ""))
        if any(entry.get("how") == "failed" for entry in manifest.get("logs", [])):
            return _refuse(golden_dir)
        return _accept(golden_dir, staging)
    result = refresh(golden_dir, staging, vlm=args.vlm, vlm_model=args.vlm_model,
                     vlm_base_url=args.vlm_base_url)
    print(result.table())
    failed = [o for o in result.outcomes if o.how == "failed"]
    diverged = [o for o in result.outcomes if o.how == "replayed" and o.first_divergent_step
                is not None]
    staged = [o for o in result.outcomes if o.staged]
    if args.accept and failed:
        return _refuse(golden_dir)
    if args.accept:
        code = _accept(golden_dir, staging)
    else:
        print(shown(f"{len(staged)} staged in {staging}; {golden_dir} is unchanged. Review the "
                    f"table, then: doraemon golden refresh {args.dir} --accept"))
        code = 0
    if failed:
        return EXIT_INPUT
    return EXIT_CHECK_FAILED if diverged else code


def _refuse(golden_dir: Path) -> int:
    print(shown(f"not accepting: a golden could not be re-recorded (see above); {golden_dir} is "
                "unchanged"))
    return EXIT_INPUT


def _accept(golden_dir: Path, staging: Path) -> int:
    from recorders.golden import accept

    moved = accept(golden_dir, staging)
    for golden, kept in moved:
        print(shown(f"accepted {golden} (the old log is kept as {kept.name})"))
    print(shown(f"{len(moved)} accepted into {golden_dir}"))
    return 0
