"""The environment: exact determinism, the clock, camera conventions, success detection."""

from __future__ import annotations

import math

import numpy as np
import pytest

from doraemon_replay.errors import HouseError, InputError
from doraemon_replay.sim.env import NavEnv
from doraemon_replay.sim.follower import ShortestPathFollower
from doraemon_replay.types import Action, wrap_angle


def _rollout(house, config, episode, actions):
    env = NavEnv(house, config)
    obs, _ = env.reset(seed=episode)
    frames = [obs]
    for a in actions:
        obs, _, term, trunc, _ = env.step(a)
        frames.append(obs)
        if term or trunc:
            break
    env.close()
    return frames


def test_two_rollouts_are_identical(house3, small_config):
    rng = np.random.default_rng(7)
    actions = [Action.move(float(rng.uniform(0, 1.7)), float(rng.uniform(-3, 3)))
               for _ in range(15)]
    a = _rollout(house3, small_config, 1, actions)
    b = _rollout(house3, small_config, 1, actions)
    assert len(a) == len(b) == 16
    for fa, fb in zip(a, b, strict=True):
        assert fa.pose == fb.pose and fa.t_ns == fb.t_ns and fa.step == fb.step
        assert np.array_equal(fa.rgb, fb.rgb)
        assert np.array_equal(fa.depth, fb.depth)
        assert np.array_equal(fa.segmentation, fb.segmentation)
        assert np.array_equal(fa.t_world_camera, fb.t_world_camera)


def test_episodes_are_deterministic_and_differ(env3):
    _, a = env3.reset(seed=0)
    _, b = env3.reset(seed=0)
    _, c = env3.reset(seed=1)
    assert a["episode"] == b["episode"]
    assert a["episode"].start != c["episode"].start
    ep = a["episode"]
    assert env3.world.grid.is_free(ep.start.x, ep.start.y)
    assert ep.geodesic_distance >= 1.5


def test_observation_contents_and_clock(env3, small_config):
    obs, _ = env3.reset(seed=2)
    sim = small_config.sim
    assert obs.rgb.shape == (sim.height, sim.width, 3) and obs.rgb.dtype == np.uint8
    assert obs.depth.dtype == np.float32 and obs.segmentation.dtype == np.int32
    assert obs.step == 0 and obs.t_ns == 0
    assert obs.intrinsics.fx == pytest.approx(sim.width / 2 / math.tan(math.radians(65.5)))
    assert obs.intrinsics.vfov_deg == pytest.approx(2 * math.degrees(math.atan(
        math.tan(math.radians(65.5)) * sim.height / sim.width)))
    cam = obs.t_world_camera
    assert cam[2, 3] == pytest.approx(sim.camera_height)
    forward = cam[:3, 2]  # OpenCV z: forward, pitched down by 0.45 rad
    assert forward[2] == pytest.approx(math.sin(sim.camera_pitch))
    assert math.atan2(forward[1], forward[0]) == pytest.approx(obs.pose.yaw)
    obs2, _, _, _, info = env3.step(Action.move(0.0, 0.5))
    assert obs2.t_ns == round((0.5 / sim.angular_speed + sim.decision_time) * 1e9)
    assert wrap_angle(obs2.pose.yaw - obs.pose.yaw) == pytest.approx(0.5)
    assert info["moved"] == 0.0


def test_depth_is_z_depth_of_the_floor(env3, small_config):
    obs, _ = env3.reset(seed=0)
    sim = small_config.sim
    k = obs.intrinsics
    v = sim.height - 1
    ray_down = (v - k.cy) / k.fy * math.cos(sim.camera_pitch) - math.sin(sim.camera_pitch)
    expected = sim.camera_height / ray_down  # z-depth where the bottom row meets the floor
    row = obs.depth[v]
    floor = obs.segmentation[v] == 0
    assert np.any(np.isclose(row[floor], expected, rtol=2e-3))


def test_follower_succeeds_and_success_needs_sight(house3, small_config):
    env = NavEnv(house3, small_config)
    wins = 0
    for index in range(4):
        _, info = env.reset(seed=index)
        follower = ShortestPathFollower(env.world, info["episode"].task.category)
        for _ in range(small_config.sim.max_steps):
            obs, reward, term, trunc, info = env.step(follower.act(env.pose))
            if term or trunc:
                break
        assert term and info["distance_to_goal"] <= 0.3
        wins += info["success"]
        assert reward == float(info["success"])
    assert wins >= 3
    # At the goal but turned away from it: the object is not in view, so no success.
    _, info = env.reset(seed=0)
    follower = ShortestPathFollower(env.world, info["episode"].task.category)
    for _ in range(small_config.sim.max_steps):
        action = follower.act(env.pose)
        if action.is_stop:
            break
        env.step(action)
    obs, _, _, _, _ = env.step(Action.move(0.0, math.pi))
    seen = {int(i) for i in np.unique(obs.segmentation)}
    _, _, term, _, info = env.step(Action.stop())
    assert term
    expected = any(g in seen and np.count_nonzero(obs.segmentation == g) >= 50
                   for g in env.episode.goal_ids)
    assert info["success"] is expected
    env.close()


def test_stop_far_from_goal_fails_and_episode_truncates(env3, small_config):
    env3.reset(seed=1)
    _, _, term, trunc, info = env3.step(Action.stop())
    assert term and not trunc and info["success"] is False
    env3.reset(seed=1)
    for _k in range(small_config.sim.max_steps):
        _, _, term, trunc, _ = env3.step(Action.move(0.0, 0.3))
        assert not term
    assert trunc
    with pytest.raises(InputError):
        env3.step(Action.move(0.1, 0.0))


def test_missing_target_category_is_refused(env3):
    with pytest.raises(HouseError, match="unicorn"):
        env3.reset(seed=0, options={"category": "unicorn"})
