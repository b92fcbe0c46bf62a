"""GOAT: goals of three kinds, lifelong episodes, per-subgoal success and SPL, logs."""

from __future__ import annotations

import numpy as np

from doraemon_replay.types import OBJECTNAV_CATEGORIES
from doraemon_replay.world.generator import generate_house
from doraemon_replay.world.goals import language_goal, resolve
from doraemon_replay.world.spec import HouseSpec


def test_every_language_goal_over_50_houses_names_one_instance():
    made = 0
    for seed in range(200, 250):
        spec = generate_house(seed)
        rng = np.random.default_rng(seed)
        for obj in spec.objects:
            if obj.category not in OBJECTNAV_CATEGORIES:
                continue
            goal = language_goal(spec, obj, rng)
            if goal is None:
                continue
            made += 1
            # Read back from the text alone: exactly this instance fits it in its house.
            assert resolve(spec, goal.text) == [obj.id], (seed, goal.text)
    assert made > 300


def test_instance_colours_vary_and_layouts_do_not_move():
    spec = generate_house(7)
    chairs = {o.color_name for s in range(20) for o in generate_house(s).objects_of("chair")}
    assert len(chairs) >= 3
    assert all(o.color_name for o in spec.objects)
    # An older spec (no colour names) still loads and its words come from its colours.
    data = spec.to_dict()
    for o in data["objects"]:
        o.pop("color_name")
    old = HouseSpec.from_dict(data)
    assert old.objects[0].color_name is None
    assert [(o.x, o.y, o.yaw, o.size) for o in old.objects] == \
        [(o.x, o.y, o.yaw, o.size) for o in spec.objects]
