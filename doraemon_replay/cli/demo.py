"""Run the whole pipeline on the embedded default: no network, no API key.

Example:

    doraemon demo
    doraemon demo --out demo-output --house-seed 3 --episodes 3

Today the demo generates a house, drives the ground-truth shortest-path
follower (a baseline that uses the simulator's knowledge, not the DORAEMON
agent) through a few episodes, and writes the map with the paths, the first
and last camera frames and a summary. It replaces its own previous output in
``--out`` and nothing else: a folder it did not make is never emptied.
"""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from doraemon_replay.cli.common import (
    add_config_flags,
    add_debug_flag,
    add_house_flags,
    config_from,
    positive_int,
)
from doraemon_replay.errors import InputError
from doraemon_replay.metrics import discrete_steps, path_length, spl

MARKER = ".doraemon-demo"


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_house_flags(p, default_seed=3)
    p.add_argument("--episodes", type=positive_int, default=3, metavar="N",
                   help="episodes to run (default: 3)")
    p.add_argument("--out", default="demo-output", metavar="DIR",
                   help="output folder (default: demo-output)")
    add_config_flags(p)
    add_debug_flag(p)


def prepare_out(out: Path) -> None:
    """Make ``out`` empty, but only if it is missing, empty, or a previous demo's output."""
    if out.exists():
        if not out.is_dir():
            raise InputError(f"{out} exists and is not a folder; choose another --out")
        if any(out.iterdir()) and not (out / MARKER).exists():
            raise InputError(f"{out} holds files the demo did not write; choose another --out")
        shutil.rmtree(out)
    out.mkdir(parents=True)
    (out / MARKER).write_text("written by 'doraemon demo'; the next demo run replaces it\n")


def run(args: argparse.Namespace) -> int:
    from doraemon_replay.sim.env import NavEnv
    from doraemon_replay.sim.follower import ShortestPathFollower
    from doraemon_replay.sim.houses import open_house
    from doraemon_replay.world.topdown import render_topdown

    config = config_from(args)
    out = Path(args.out)
    house = open_house(config, house_seed=args.house_seed, mjcf=args.mjcf, targets=args.targets)
    prepare_out(out)
    env = NavEnv(house, config)
    rows = []
    paths = []
    goals: set[int] = set()
    for index in tqdm(range(args.episodes), desc="episodes", unit="ep"):
        obs, info = env.reset(seed=index)
        episode = info["episode"]
        goals.update(episode.goal_ids)
        follower = ShortestPathFollower(env.world, episode.task.category)
        xy = [env.pose.xy()]
        first = obs.rgb
        steps = 0
        converted = 0
        walked = 0.0
        while True:
            action = follower.act(env.pose)
            obs, _, terminated, truncated, info = env.step(action)
            steps += 1
            walked += info["moved"]
            converted += discrete_steps(action.type, info["moved"], action.theta,
                                        forward_step=config.steps.forward_step,
                                        delta_theta_deg=config.steps.delta_theta_deg)
            xy.append(env.pose.xy())
            if terminated or truncated:
                break
        stem = f"house{house.spec.seed}_ep{index:03d}"
        cv2.imwrite(str(out / f"{stem}_first.png"), first[..., ::-1])
        cv2.imwrite(str(out / f"{stem}_last.png"), obs.rgb[..., ::-1])
        path = np.array(xy)
        paths.append(path)
        rows.append({
            "episode": index, "target": episode.task.category, "steps": steps,
            "discrete_steps": converted, "success": bool(info["success"]),
            "geodesic_distance": round(episode.geodesic_distance, 4),
            "path_length": round(walked, 4), "net_displacement": round(float(
                np.hypot(*(path[-1] - path[0]))), 4),
            "spl": round(spl(bool(info["success"]), episode.geodesic_distance, walked) or 0.0, 4),
            "polyline_length": round(path_length(path), 4),
        })
    env.close()
    image = render_topdown(house.spec, parts=house.parts(), goal_ids=tuple(sorted(goals)))
    for path in paths:
        overlay = render_topdown(house.spec, parts=house.parts(), path=path, labels=False)
        mask = np.any(overlay != render_topdown(house.spec, parts=house.parts(), labels=False),
                      axis=2)
        image[mask] = overlay[mask]
    cv2.imwrite(str(out / "map.png"), image)
    summary = {"house_seed": house.spec.seed, "policy": "shortest_path_follower (ground truth)",
               "config_hash": config.hash(), "episodes": rows}
    (out / "summary.json").write_text(json.dumps(summary, indent=2, sort_keys=True) + "\n")
    print(f"{'ep':>3} {'target':<11} {'steps':>5} {'conv':>5} {'success':>7} {'SPL':>5} "
          f"{'path m':>7} {'geo m':>6}")
    for r in rows:
        print(f"{r['episode']:>3} {r['target']:<11} {r['steps']:>5} {r['discrete_steps']:>5} "
              f"{r['success']!s:>7} {r['spl']:>5.2f} {r['path_length']:>7.2f} "
              f"{r['geodesic_distance']:>6.2f}")
    sr = sum(r["success"] for r in rows) / len(rows)
    print(f"policy: ground-truth shortest-path follower (a baseline, not DORAEMON); SR {sr:.2f}")
    print(f"wrote {out}/map.png, {out}/summary.json and first/last frames of each episode")
    print(f"next: doraemon sim --house-seed {house.spec.seed} --out house.png --episodes 3")
    return 0
