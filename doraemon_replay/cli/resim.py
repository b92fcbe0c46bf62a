"""Re-simulate a sim log in closed loop: rebuild its house, run the episode again in MuJoCo
with VLM answers from the log's cache, and write the new log flat into --out.

Example:

    doraemon resim logs/house3_ep000_seed2276155542799778241.mcap --out resim/
    doraemon resim LOG --out resim/ --set stuck.window=5 --vlm-cache fallback --vlm standin

With no overrides the new log matches the old one in every decision. On a
cache miss it stops with the miss (--vlm-cache replay, the default) or asks
the backend named by --vlm (--vlm-cache fallback). A robot log is refused
(exit 3): there is no house to rebuild.
"""

from __future__ import annotations

import argparse

from doraemon_replay.cli.common import add_debug_flag, add_vlm_flags


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("log", metavar="LOG")
    p.add_argument("--out", required=True, metavar="DIR")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--force", action="store_true")
    add_vlm_flags(p, default_cache="replay", cache_choices=("replay", "fallback"))
    add_debug_flag(p)


def run(args: argparse.Namespace) -> int:
    from recorders.resim import resim

    vlm = args.vlm if args.vlm_cache == "fallback" else None
    path, result = resim(args.log, args.out, overrides=args.overrides, cache_mode=args.vlm_cache,
                         vlm=vlm, vlm_model=args.vlm_model, vlm_base_url=args.vlm_base_url,
                         force=args.force)
    spl = "-" if result.spl is None else f"{result.spl:.2f}"
    print(f"resimulated {args.log}: success={result.success} spl={spl} steps={result.steps} "
          f"{result.stop_reason} -> {path}")
    return 0
