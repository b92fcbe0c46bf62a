"""Compile a :class:`HouseSpec` (or a user's MJCF file) into a MuJoCo model with the agent's body.

Built with ``mujoco.MjSpec``: no XML strings. The agent is a kinematic
cylinder on slide-x, slide-y and hinge-z joints carrying the RGB-D camera;
it is hidden from its own camera by geom group.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

from doraemon_replay.config import SimConfig
from doraemon_replay.errors import HouseError, InputError
from doraemon_replay.numeric import fixedmath
from doraemon_replay.world.geometry import Obstacles2D
from doraemon_replay.world.parts import Part, house_parts
from doraemon_replay.world.spec import HouseSpec, ObjectSpec

AGENT_GROUP = 3  # geom group of the agent's own body, hidden from its camera
CAMERA_NAME = "agent_eye"


@dataclass
class CompiledHouse:
    """A compiled model with what the sim needs beside it."""

    spec: HouseSpec
    model: mujoco.MjModel
    geom_owner: np.ndarray  # object id per geom (0: structure, floor, agent)
    obstacles: Obstacles2D
    agent_geom: int
    camera_id: int
    qpos_adr: tuple[int, int, int]  # x, y, yaw

    def parts(self) -> list[Part]:
        """The primitives of the scene (the agent excluded), for maps and 2D geometry."""
        if self.spec.source == "generated":
            return house_parts(self.spec)
        data = mujoco.MjData(self.model)
        mujoco.mj_kinematics(self.model, data)
        agent = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, "agent")
        return model_parts(self.model, data, self.geom_owner, skip_body=agent)


def _camera_xyaxes(pitch: float) -> list[float]:
    # Camera looks along its -z; x = agent's right (-y of the body), y = up tilted by the pitch.
    return [0.0, -1.0, 0.0, -math.sin(pitch), 0.0, math.cos(pitch)]


def _add_agent(spec: mujoco.MjSpec, cfg: SimConfig) -> None:
    body = spec.worldbody.add_body(name="agent", pos=[0.0, 0.0, 0.0])
    body.add_joint(name="agent_x", type=mujoco.mjtJoint.mjJNT_SLIDE, axis=[1.0, 0.0, 0.0])
    body.add_joint(name="agent_y", type=mujoco.mjtJoint.mjJNT_SLIDE, axis=[0.0, 1.0, 0.0])
    body.add_joint(name="agent_yaw", type=mujoco.mjtJoint.mjJNT_HINGE, axis=[0.0, 0.0, 1.0])
    body.add_geom(name="agent_body", type=mujoco.mjtGeom.mjGEOM_CYLINDER,
                  size=[cfg.agent_radius, cfg.agent_height / 2, 0.0],
                  pos=[0.0, 0.0, cfg.agent_height / 2], rgba=[0.2, 0.4, 0.9, 1.0],
                  group=AGENT_GROUP, contype=0, conaffinity=0, mass=1.0)
    fovy = math.degrees(2.0 * math.atan(math.tan(math.radians(cfg.hfov_deg) / 2.0)
                                        * cfg.height / cfg.width))
    body.add_camera(name=CAMERA_NAME, pos=[0.0, 0.0, cfg.camera_height],
                    xyaxes=_camera_xyaxes(cfg.camera_pitch), fovy=fovy)


def _configure_visual(spec: mujoco.MjSpec, cfg: SimConfig) -> None:
    spec.visual.global_.offwidth = max(cfg.width, 64)
    spec.visual.global_.offheight = max(cfg.height, 64)
    spec.visual.quality.offsamples = 0  # no multisampling: exact depth and ids at edges
    spec.visual.quality.shadowsize = 0
    spec.visual.map.znear = 0.005
    spec.visual.map.zfar = 50.0
    spec.visual.headlight.ambient = [0.45, 0.45, 0.45]
    spec.visual.headlight.diffuse = [0.5, 0.5, 0.5]
    spec.visual.headlight.specular = [0.0, 0.0, 0.0]
    spec.stat.extent = 1.0  # so znear/zfar above are metres
    spec.stat.center = [0.0, 0.0, 0.0]


_SHAPES = {"box": mujoco.mjtGeom.mjGEOM_BOX, "cylinder": mujoco.mjtGeom.mjGEOM_CYLINDER,
           "sphere": mujoco.mjtGeom.mjGEOM_SPHERE}


def _add_part(spec: mujoco.MjSpec, part: Part, name: str) -> None:
    half = part.half
    size = {"box": [half[0], half[1], half[2]], "cylinder": [half[0], half[2], 0.0],
            "sphere": [half[0], 0.0, 0.0]}[part.shape]
    spec.worldbody.add_geom(
        name=name, type=_SHAPES[part.shape], size=size, pos=[part.x, part.y, part.z],
        quat=[math.cos(part.yaw / 2), 0.0, 0.0, math.sin(part.yaw / 2)], rgba=list(part.rgba),
        contype=0, conaffinity=0, group=0,
    )


def _finish(spec: HouseSpec, model: mujoco.MjModel, owner_by_geom: np.ndarray,
            obstacles: Obstacles2D) -> CompiledHouse:
    agent_geom = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "agent_body")
    cam = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, CAMERA_NAME)
    x, y, yaw = (int(model.jnt_qposadr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, n)])
                 for n in ("agent_x", "agent_y", "agent_yaw"))
    return CompiledHouse(spec, model, owner_by_geom, obstacles, agent_geom, cam, (x, y, yaw))


def compile_house(spec: HouseSpec, cfg: SimConfig) -> CompiledHouse:
    """Compile a generated house; the same spec and config give the same model."""
    if spec.source == "mjcf":
        if not spec.mjcf_path:
            raise HouseError("an MJCF house spec needs its mjcf_path")
        return load_mjcf(Path(spec.mjcf_path), None, cfg, spec=spec)
    mj = mujoco.MjSpec()
    mj.modelname = f"house_{spec.seed}"
    _configure_visual(mj, cfg)
    parts = house_parts(spec)
    counters: dict[str, int] = {}
    owners = []
    for part in parts:
        prefix = f"obj{part.owner}" if part.owner else part.kind
        k = counters.get(prefix, 0)
        counters[prefix] = k + 1
        _add_part(mj, part, f"{prefix}_{k}")
        owners.append(part.owner)
    _add_agent(mj, cfg)
    model = mj.compile()
    owner_by_geom = np.zeros(model.ngeom, dtype=np.int32)
    owner_by_geom[: len(owners)] = owners
    obstacles = Obstacles2D.from_parts(parts, body_height=cfg.agent_height)
    return _finish(spec, model, owner_by_geom, obstacles)


def load_mjcf(path: Path, targets: Path | None, cfg: SimConfig, *,
              spec: HouseSpec | None = None) -> CompiledHouse:
    """A user's MJCF scene plus a JSON naming its target objects.

    The targets JSON is ``{"objects": [{"id": 1, "category": "chair", "body": "chair_1"}],
    "bounds": [xmin, ymin, xmax, ymax]}``; every geom of a named body (and its
    children) gets that object id. ``bounds`` defaults to the geometry's extent.
    """
    try:
        mj = mujoco.MjSpec.from_file(str(path))
    except (ValueError, OSError) as exc:
        raise HouseError(f"{path}: MJCF does not load: {str(exc).splitlines()[0]}") from None
    _configure_visual(mj, cfg)
    _add_agent(mj, cfg)
    try:
        model = mj.compile()
    except ValueError as exc:
        raise HouseError(f"{path}: MJCF does not compile: {str(exc).splitlines()[0]}") from None
    if spec is not None:
        entries = list(spec.extra.get("targets", []))
        bounds: list[float] | None = list(spec.bounds)
    else:
        entries, bounds = _read_targets(targets)
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    owner_by_geom = np.zeros(model.ngeom, dtype=np.int32)
    objects = []
    for entry in entries:
        bid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, str(entry["body"]))
        if bid < 0:
            raise HouseError(f"{targets or path}: no body named {entry['body']!r} in {path}")
        subtree = {bid} | {b for b in range(model.nbody) if _has_ancestor(model, b, bid)}
        geoms = [g for g in range(model.ngeom) if model.geom_bodyid[g] in subtree]
        owner_by_geom[geoms] = int(entry["id"])
        pos = data.xpos[bid]
        lo, hi = _geoms_aabb(model, data, geoms)
        objects.append(ObjectSpec(int(entry["id"]), str(entry["category"]), None,
                                  float(pos[0]), float(pos[1]), 0.0,
                                  (float(hi[0] - lo[0]), float(hi[1] - lo[1]), float(hi[2] - lo[2])),
                                  (0.5, 0.5, 0.5)))
    agent_body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "agent")
    parts = model_parts(model, data, owner_by_geom, skip_body=agent_body)
    obstacles = Obstacles2D.from_parts(parts, body_height=cfg.agent_height)
    if not bounds:
        x0, y0, x1, y1 = obstacles.extent()
        bounds = [x0, y0, x1, y1]
    house = spec or HouseSpec(seed=None, rooms=(), walls=(), doors=(), objects=tuple(objects),
                              # four numbers, by the targets file's documented form
                              bounds=tuple(bounds), source="mjcf",  # type: ignore[arg-type]
                              mjcf_path=str(Path(path).resolve()),
                              extra={"targets": [dict(e) for e in entries]})
    return _finish(house, model, owner_by_geom, obstacles)


def _read_targets(targets: Path | None) -> tuple[list[dict[str, object]], list[float] | None]:
    if targets is None:
        raise InputError("an MJCF scene needs a targets JSON naming its target objects (--targets)")
    try:
        data = json.loads(Path(targets).read_text())
        entries = list(data["objects"])
        for e in entries:
            int(e["id"]), str(e["category"]), str(e["body"])
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise InputError(f"{targets}: not a valid targets JSON ({exc}); expected "
                         '{"objects": [{"id": 1, "category": "chair", "body": "NAME"}]}') from None
    return entries, data.get("bounds")


def _has_ancestor(model: mujoco.MjModel, body: int, ancestor: int) -> bool:
    while body > 0:
        body = int(model.body_parentid[body])
        if body == ancestor:
            return True
    return False


def _geoms_aabb(model: mujoco.MjModel, data: mujoco.MjData,
                geoms: list[int]) -> tuple[np.ndarray, np.ndarray]:
    lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
    for g in geoms:
        c, h = model.geom_aabb[g, :3], model.geom_aabb[g, 3:]
        corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * h + c
        world = fixedmath.matmul(corners, data.geom_xmat[g].reshape(3, 3).T) + data.geom_xpos[g]
        lo, hi = np.minimum(lo, world.min(axis=0)), np.maximum(hi, world.max(axis=0))
    if not np.all(np.isfinite(lo)):
        return np.zeros(3), np.zeros(3)
    return lo, hi


def model_parts(model: mujoco.MjModel, data: mujoco.MjData, owner_by_geom: np.ndarray, *,
                skip_body: int) -> list[Part]:
    """Primitive parts of an arbitrary model: upright cylinders and spheres stay discs,
    boxes keep their yaw, anything else becomes its world-aligned bounding box."""
    parts = []
    for g in range(model.ngeom):
        if int(model.geom_bodyid[g]) == skip_body or model.geom_type[g] == mujoco.mjtGeom.mjGEOM_PLANE:
            continue
        gtype = int(model.geom_type[g])
        pos = data.geom_xpos[g]
        mat = data.geom_xmat[g].reshape(3, 3)
        size = model.geom_size[g]
        upright = abs(mat[2, 2]) > 0.999
        owner = int(owner_by_geom[g])
        kind = "object" if owner else "wall"
        if gtype == mujoco.mjtGeom.mjGEOM_BOX and upright:
            yaw = math.atan2(mat[1, 0], mat[0, 0])
            parts.append(Part("box", pos[0], pos[1], pos[2], (size[0], size[1], size[2]), yaw,
                              (0.5, 0.5, 0.5, 1), owner, kind))
        elif gtype in (mujoco.mjtGeom.mjGEOM_CYLINDER, mujoco.mjtGeom.mjGEOM_CAPSULE) and upright:
            hz = size[1] + (size[0] if gtype == mujoco.mjtGeom.mjGEOM_CAPSULE else 0.0)
            parts.append(Part("cylinder", pos[0], pos[1], pos[2], (size[0], size[0], hz), 0.0,
                              (0.5, 0.5, 0.5, 1), owner, kind))
        elif gtype == mujoco.mjtGeom.mjGEOM_SPHERE:
            parts.append(Part("sphere", pos[0], pos[1], pos[2], (size[0],) * 3, 0.0,
                              (0.5, 0.5, 0.5, 1), owner, kind))
        else:
            lo, hi = _geoms_aabb(model, data, [g])
            c, h = (lo + hi) / 2, (hi - lo) / 2
            parts.append(Part("box", c[0], c[1], c[2], (h[0], h[1], h[2]), 0.0,
                              (0.5, 0.5, 0.5, 1), owner, kind))
    return parts
