"""Move VLM answers between logs: export the /doraemon/vlm records of logs into one cache file,
or merge cache files.

Example:

    doraemon cache export logs/*.mcap --out answers.vlmcache.jsonl
    doraemon cache import more.vlmcache.jsonl other.vlmcache.jsonl --out merged.vlmcache.jsonl

A cache file is JSON lines: a header, then one record per answered request
(the same records a log's /doraemon/vlm topic holds; no API key is ever in
them). Replay and resim read one with --vlm-cache-file.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from doraemon_replay.cli.common import add_debug_flag
from doraemon_replay.cli.printable import shown
from doraemon_replay.files.inputs import check_input
from doraemon_replay.files.outputs import atomic_output, check_output


def add_arguments(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="action", metavar="ACTION", required=True,
                           parser_class=type(p))
    exp = sub.add_parser("export", help="logs -> one cache file")
    exp.add_argument("logs", nargs="+", metavar="LOG")
    exp.add_argument("--out", required=True, metavar="FILE")
    exp.add_argument("--force", action="store_true")
    add_debug_flag(exp)
    imp = sub.add_parser("import", help="cache files -> one merged cache file")
    imp.add_argument("caches", nargs="+", metavar="CACHE")
    imp.add_argument("--out", required=True, metavar="FILE")
    imp.add_argument("--force", action="store_true")
    add_debug_flag(imp)
    add_debug_flag(p)


def run(args: argparse.Namespace) -> int:
    from doraemon_replay.log.reader import EpisodeLog
    from doraemon_replay.vlm.cache import ResponseCache

    sources = args.logs if args.action == "export" else args.caches
    for src in sources:  # a FIFO or a folder is refused before anything is read
        check_input(src)
    out = check_output(args.out, force=args.force, inputs=sources, atomic=True)
    cache = ResponseCache()
    for src in sources:
        before = len(cache)
        if args.action == "export":
            with EpisodeLog(src) as log:
                for record in log.vlm_records():
                    cache.add(record)
        else:
            _check_cache_file(Path(src))
            for entry in ResponseCache.load(Path(src)).records():
                cache.add(entry)
        print(shown(f"{src}: {len(cache) - before} new answers"))
    with atomic_output(out, force=args.force, inputs=sources) as part:
        cache.save(part)
    print(shown(f"wrote {len(cache)} answers to {out}"))
    return 0


def _check_cache_file(path: Path) -> None:
    """Each record line of a cache file checked as a log's /doraemon/vlm record is."""
    import json

    from doraemon_replay.errors import InputError
    from doraemon_replay.log.schema import VLM
    from doraemon_replay.log.validate import problem

    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except (OSError, UnicodeDecodeError):
        return  # ResponseCache.load names what is wrong with the file itself
    for number, line in enumerate(lines[1:], start=2):
        if not line.strip():
            continue
        try:
            record = json.loads(line)
        except (json.JSONDecodeError, RecursionError):
            raise InputError(f"{path}, line {number}: not JSON; the cache file is damaged "
                             "or was edited") from None
        what = problem(VLM, record)
        if what is not None:
            raise InputError(f"{path}, line {number}: bad cache record: {what}; the cache "
                             "file is damaged or was edited")
