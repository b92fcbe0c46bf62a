"""Look at a house: write its top-down map and print what is in it.

Example:

    doraemon sim --house-seed 3 --out house.png
    doraemon sim --house-seed 3 --out house.png --spec-out house.json --episodes 3
    doraemon sim --house-seed 3 --out house.png --goals        # GOAT goals of the house
    doraemon sim --mjcf my_flat.xml --targets my_flat_targets.json --out flat.png

The same seed gives the same house and the same image bytes on every run.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import cv2

from doraemon_replay.cli.common import (
    add_config_flags,
    add_debug_flag,
    add_house_flags,
    config_from,
    non_negative_int,
)
from doraemon_replay.cli.printable import shown
from doraemon_replay.errors import InputError, UsageError
from doraemon_replay.files.outputs import check_output, write_bytes
from doraemon_replay.world.spec import HouseSpec


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_house_flags(p)
    p.add_argument("--out", required=True, metavar="PNG", help="where to write the top-down map")
    p.add_argument("--spec-out", default=None, metavar="JSON", help="also write the house spec")
    p.add_argument("--episodes", type=non_negative_int, default=0, metavar="N",
                   help="also list the first N episodes of the house")
    p.add_argument("--target", default=None, metavar="CATEGORY",
                   help="with --episodes: force this target category")
    p.add_argument("--goals", action="store_true",
                   help="also list the house's GOAT goals (category, language, image)")
    p.add_argument("--force", action="store_true", help="overwrite existing output files")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    add_config_flags(p)
    add_debug_flag(p)


def summary(spec: HouseSpec) -> dict[str, object]:
    return {
        "seed": spec.seed, "attempt": spec.attempt, "source": spec.source,
        "bounds_m": list(spec.bounds),
        "rooms": [{"id": r.id, "type": r.type, "area_m2": round(r.area, 2)} for r in spec.rooms],
        "doors": len(spec.doors),
        "objects": [{"id": o.id, "category": o.category, "room": o.room,
                     "xy": [o.x, o.y]} for o in spec.objects],
        "categories": spec.categories(),
    }


def run(args: argparse.Namespace) -> int:
    from doraemon_replay.sim.houses import open_house
    from doraemon_replay.world.episodes import make_episode
    from doraemon_replay.world.navworld import NavWorld
    from doraemon_replay.world.topdown import render_topdown

    config = config_from(args)
    out = Path(args.out)
    if out.suffix.lower() != ".png":
        raise UsageError(f"--out must name a .png file, got {out}")
    check_output(out, force=args.force)
    if args.spec_out:
        check_output(args.spec_out, force=args.force, flag="--spec-out")
    house = open_house(config, house_seed=args.house_seed, mjcf=args.mjcf, targets=args.targets)
    spec = house.spec
    world = NavWorld(spec, house.obstacles, config)
    episodes = [make_episode(world, i, category=args.target) for i in range(args.episodes)]
    image = render_topdown(spec, parts=house.parts())
    ok, buf = cv2.imencode(".png", image)
    if not ok:
        raise InputError(f"could not encode {out}")
    write_bytes(out, buf.tobytes(), force=args.force)
    if args.spec_out:
        write_bytes(args.spec_out, (spec.to_json() + "\n").encode(), force=args.force,
                    flag="--spec-out")
    info = summary(spec)
    info["episodes"] = [e.to_dict() for e in episodes]
    goals = []
    if args.goals:
        from doraemon_replay.world.goals import house_goals

        goals = house_goals(world)
        info["goals"] = [g.to_dict() for g in goals]
    if args.json:
        json.dump(info, sys.stdout, indent=2, sort_keys=True)
        sys.stdout.write("\n")
        return 0
    label = f"seed {spec.seed}" if spec.source == "generated" else spec.mjcf_path
    print(f"house {label}: {len(spec.rooms)} rooms, {len(spec.doors)} doors, "
          f"{len(spec.objects)} objects (attempt {spec.attempt})")
    for r in spec.rooms:
        objs = ", ".join(f"{o.category}#{o.id}" for o in spec.objects if o.room == r.id)
        print(f"  room {r.id} {r.type:<12} {r.area:5.1f} m2  {objs or '-'}")
    if spec.source != "generated":
        for o in spec.objects:
            print(f"  target {o.category}#{o.id} at ({o.x:.2f}, {o.y:.2f})")
    print(f"  targets present: {', '.join(c for c in spec.categories())}")
    for e in episodes:
        print(f"  episode {e.index}: find {e.task.category} from ({e.start.x:.2f}, {e.start.y:.2f})"
              f", geodesic {e.geodesic_distance:.2f} m")
    for g in goals:
        view = (f" from ({g.view.x:.2f}, {g.view.y:.2f}, yaw {g.view.yaw:.2f})"
                if g.view is not None else "")
        print(f"  goal {g.kind:<8} {g.text:<45} objects {','.join(map(str, g.object_ids))}{view}")
    print(shown(f"map written to {out}" + (f", spec to {args.spec_out}" if args.spec_out else "")))
    return 0

