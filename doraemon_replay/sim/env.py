"""The Gymnasium-style object-navigation environment over a MuJoCo house.

``reset(seed=index)`` starts episode ``index`` of the house (or the episode in
``options["episode"]``); ``step(action)`` rotates by ``theta``, walks ``r``
without ever entering an obstacle, advances the sim clock and renders the new
frame. Observations are :class:`~doraemon_replay.types.Observation` records,
not Gymnasium space samples; ``observation_space`` describes their arrays.
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium
import mujoco
import numpy as np
from gymnasium import spaces

from doraemon_replay.config import Config
from doraemon_replay.errors import InputError
from doraemon_replay.numeric import fixedmath
from doraemon_replay.sim.build import CompiledHouse, compile_house
from doraemon_replay.sim.render import RgbdRenderer
from doraemon_replay.types import Action, CameraIntrinsics, Observation, Pose, wrap_angle
from doraemon_replay.world.episodes import Episode, make_episode
from doraemon_replay.world.motion import move_forward
from doraemon_replay.world.navworld import NavWorld
from doraemon_replay.world.spec import HouseSpec

_CV_FROM_MJ = np.diag([1.0, -1.0, -1.0])  # MuJoCo camera axes (x right, y up, z back) -> OpenCV


class NavEnv(gymnasium.Env[Observation, Action]):
    """One house, many episodes. Not thread-safe: it owns a GL context."""

    # ``metadata`` is gymnasium.Env's own, {"render_modes": []}: no render modes.
    # Where NavEnv parts from gymnasium's types (declared once here, each for its reason):
    # ``spec`` is the house (the recorders read ``env.spec``), not a registry ``EnvSpec``, as
    # NavEnv is never registered; the spaces describe the arrays inside an Observation and
    # an Action (the module doc), not the records themselves.
    spec: HouseSpec  # type: ignore[assignment]
    observation_space: spaces.Dict  # type: ignore[assignment]
    action_space: spaces.Box  # type: ignore[assignment]

    def __init__(self, house: HouseSpec | CompiledHouse, config: Config | None = None, *,
                 render: bool = True) -> None:
        self.config = config or Config()
        sim = self.config.sim
        self.house = house if isinstance(house, CompiledHouse) else compile_house(house, sim)
        self.spec = self.house.spec
        self.world = NavWorld(self.spec, self.house.obstacles, self.config)
        self.data = mujoco.MjData(self.house.model)
        self.renderer = RgbdRenderer(self.house, sim) if render else None
        self.intrinsics = CameraIntrinsics.from_hfov(sim.width, sim.height, sim.hfov_deg)
        self.observation_space = spaces.Dict({
            "rgb": spaces.Box(0, 255, (sim.height, sim.width, 3), np.uint8),
            "depth": spaces.Box(0.0, np.inf, (sim.height, sim.width), np.float32),
            "segmentation": spaces.Box(0, np.iinfo(np.int32).max, (sim.height, sim.width), np.int32),
        })
        self.action_space = spaces.Box(np.array([0.0, -math.pi]), np.array([np.inf, math.pi]),
                                       dtype=np.float64)
        self.episode: Episode | None = None
        self._pose = Pose(0.0, 0.0)
        self._step = 0
        self._t_ns = 0
        self._done = False
        self._last_obs: Observation | None = None
        # The step at which the episode is truncated (GOAT sets it per subgoal); None:
        # sim.max_steps.
        self.step_limit: int | None = None

    # -- Gymnasium API -------------------------------------------------------------------
    def reset(self, *, seed: int | None = None,
              options: dict[str, Any] | None = None) -> tuple[Observation, dict[str, Any]]:
        """Start an episode: ``options["episode"]`` if given, else episode ``seed`` (default 0)."""
        super().reset(seed=seed)
        options = options or {}
        episode = options.get("episode")
        if episode is None:
            episode = make_episode(self.world, int(seed or 0), category=options.get("category"))
        if not isinstance(episode, Episode):
            raise InputError("options['episode'] must be an Episode")
        self.episode = episode
        self._pose = episode.start
        self._step = 0
        self._t_ns = 0
        self._done = False
        obs = self._observe()
        dist, _ = self.world.distance_to_goal(self._pose.x, self._pose.y, episode.task.category)
        return obs, {"episode": episode, "distance_to_goal": dist}

    def step(self, action: Action) -> tuple[Observation, float, bool, bool, dict[str, Any]]:
        if self.episode is None:
            raise InputError("call reset() before step()")
        if self._done:
            raise InputError("the episode has ended; call reset() to start another")
        sim = self.config.sim
        before = self._pose
        if action.is_stop:
            moved, collided, after, turn = 0.0, False, before, 0.0
        else:
            turn = action.theta
            yaw = wrap_angle(before.yaw + turn)
            res = move_forward(self.house.obstacles, before.x, before.y, yaw, action.r,
                               radius=sim.agent_radius, margin=sim.clearance_margin,
                               probe_step=sim.probe_step, slide=sim.slide)
            moved, collided = res.moved, res.collided
            after = Pose(res.x, res.y, 0.0, yaw)
        duration = abs(turn) / sim.angular_speed + moved / sim.linear_speed + sim.decision_time
        self._pose = after
        self._step += 1
        self._t_ns += round(duration * 1e9)
        obs = self._observe()
        terminated = action.is_stop
        limit = self.step_limit if self.step_limit is not None else sim.max_steps
        truncated = not terminated and self._step >= limit
        self._done = terminated or truncated
        # The episode's goal objects: every instance of the category for ObjectNav, one
        # instance for a GOAT instance goal.
        goals = self.episode.goal_ids
        dist, _ = self.world.distance_to_objects(after.x, after.y, goals)
        success, found = (self.world.success_among(after.x, after.y, goals, obs.segmentation)
                          if terminated else (False, None))
        info = {"moved": moved, "collided": collided, "pose_before": before, "pose_after": after,
                "duration_s": duration, "distance_to_goal": dist, "success": success,
                "found_object": found}
        return obs, float(success), terminated, truncated, info

    def continue_with(self, episode: Episode) -> tuple[Observation, dict[str, Any]]:
        """GOAT: the next subgoal from where the body stands; step count and sim time go on."""
        if self._last_obs is None:
            raise InputError("call reset() before continue_with()")
        self.episode = episode
        self._done = False
        dist, _ = self.world.distance_to_objects(self._pose.x, self._pose.y, episode.goal_ids)
        return self._last_obs, {"episode": episode, "distance_to_goal": dist}

    def render_view(self, pose: Pose) -> Observation:
        """A frame from another pose (a GOAT goal image); the body's own pose is unchanged."""
        here, last = self._pose, self._last_obs
        self._pose = pose
        try:
            obs = self._observe()
        finally:
            self._pose, self._last_obs = here, last
            self._set_pose(here)
        return obs

    def close(self) -> None:
        if self.renderer is not None:
            self.renderer.close()
            self.renderer = None

    # -- internals -----------------------------------------------------------------------
    @property
    def pose(self) -> Pose:
        return self._pose

    def _set_pose(self, pose: Pose) -> None:
        x, y, yaw = self.house.qpos_adr
        self.data.qpos[x] = pose.x
        self.data.qpos[y] = pose.y
        self.data.qpos[yaw] = pose.yaw
        mujoco.mj_kinematics(self.house.model, self.data)
        mujoco.mj_camlight(self.house.model, self.data)

    def _observe(self) -> Observation:
        self._set_pose(self._pose)
        cam = self.house.camera_id
        t_wc = np.eye(4)
        t_wc[:3, :3] = fixedmath.matmul(self.data.cam_xmat[cam].reshape(3, 3), _CV_FROM_MJ)
        t_wc[:3, 3] = self.data.cam_xpos[cam]
        h, w = self.config.sim.height, self.config.sim.width
        if self.renderer is not None:
            rgb, depth, seg = self.renderer.render(self.data)
        else:
            rgb = np.zeros((h, w, 3), np.uint8)
            depth = np.zeros((h, w), np.float32)
            seg = np.zeros((h, w), np.int32)
        obs = Observation(rgb=rgb, depth=depth, pose=self._pose, intrinsics=self.intrinsics,
                          t_world_camera=t_wc, step=self._step, t_ns=self._t_ns, segmentation=seg)
        self._last_obs = obs
        return obs
