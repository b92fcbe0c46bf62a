"""Simulator figures: steps per second, house generation and compile, geodesic field, memory."""

from __future__ import annotations

import math
import os
import time

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")

from bench.common import peak_rss_mib
from doraemon_replay.config import Config, apply_overrides
from doraemon_replay.sim.build import compile_house
from doraemon_replay.sim.env import NavEnv
from doraemon_replay.types import Action
from doraemon_replay.world.generator import generate_house
from doraemon_replay.world.navworld import NavWorld


def steps_per_second(width: int, height: int, steps: int = 200) -> float:
    config = apply_overrides(Config(), [f"sim.width={width}", f"sim.height={height}",
                                        "sim.max_steps=100000"])
    env = NavEnv(generate_house(3), config)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    actions = [Action.move(float(rng.uniform(0, 1.7)), float(rng.uniform(-math.pi, math.pi)))
               for _ in range(steps)]
    env.step(actions[0])  # warm-up
    t0 = time.perf_counter()
    for a in actions:
        env.step(a)
    dt = time.perf_counter() - t0
    env.close()
    return steps / dt


def generation_and_compile(seeds: range) -> tuple[float, float]:
    gen, comp = [], []
    cfg = Config().sim
    for s in seeds:
        t0 = time.perf_counter()
        spec = generate_house(s)
        t1 = time.perf_counter()
        compile_house(spec, cfg)
        t2 = time.perf_counter()
        gen.append(t1 - t0)
        comp.append(t2 - t1)
    return float(np.mean(gen)), float(np.mean(comp))


def geodesic_field_time() -> float:
    spec = generate_house(3)
    house = compile_house(spec, Config().sim)
    times = []
    for oid in [o.id for o in spec.objects][:5]:
        world = NavWorld(spec, house.obstacles, Config())
        t0 = time.perf_counter()
        world.grid.distance_field(world.viewpoints(oid))
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


EPISODE_SNIPPET = """
import os, math, numpy as np
os.environ.setdefault('MUJOCO_GL', 'egl')
from doraemon_replay.config import Config
from doraemon_replay.sim.env import NavEnv
from doraemon_replay.types import Action
from doraemon_replay.world.generator import generate_house
env = NavEnv(generate_house(3), Config())
env.reset(seed=0)
rng = np.random.default_rng(0)
for _ in range(40):
    _, _, term, trunc, _ = env.step(Action.move(float(rng.uniform(0, 1.7)), float(rng.uniform(-3, 3))))
    if term or trunc:
        break
"""


def episode_peak_rss_mib() -> float:
    return peak_rss_mib(EPISODE_SNIPPET)


def run() -> dict[str, tuple[float, str]]:
    gen, comp = generation_and_compile(range(10))
    return {
        "sim_steps_per_s_640x360": (steps_per_second(640, 360), "steps/s"),
        "sim_steps_per_s_320x180": (steps_per_second(320, 180), "steps/s"),
        "house_generate_s": (gen, "s"),
        "house_compile_s": (comp, "s"),
        "geodesic_field_s": (geodesic_field_time(), "s"),
        "episode_40_steps_peak_rss_mib": (episode_peak_rss_mib(), "MiB"),
    }
