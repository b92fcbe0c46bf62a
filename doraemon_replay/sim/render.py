"""RGB, depth and segmentation from the agent's camera in two offscreen passes.

One pass renders colour and reads colour and depth together with
``mjr_readPixels``; a second pass with MuJoCo's segmentation flags reads the
ids. Multisampling is off (exact depth and ids at edges) and so are shadows,
unless the config asks for them.
"""

from __future__ import annotations

import os

import mujoco
import numpy as np

from doraemon_replay.config import SimConfig
from doraemon_replay.errors import DoraemonError
from doraemon_replay.sim.build import AGENT_GROUP, CompiledHouse

os.environ.setdefault("MUJOCO_GL", "egl")


class RenderError(DoraemonError):
    """No OpenGL context could be made (set MUJOCO_GL=egl or osmesa)."""


class RgbdRenderer:
    """Offscreen renderer bound to one compiled house; not thread-safe (one GL context)."""

    def __init__(self, house: CompiledHouse, cfg: SimConfig) -> None:
        self.model = house.model
        self.width, self.height = cfg.width, cfg.height
        try:
            self._gl = mujoco.GLContext(self.width, self.height)
            self._gl.make_current()
        except Exception as exc:  # the GL backends raise assorted types
            raise RenderError(f"cannot create an OpenGL context ({exc}); "
                              "set MUJOCO_GL=egl (or osmesa) for headless rendering") from None
        self._con = mujoco.MjrContext(self.model, mujoco.mjtFontScale.mjFONTSCALE_150)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._con)
        self._scene = mujoco.MjvScene(self.model, maxgeom=max(1000, self.model.ngeom + 100))
        self._scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = int(cfg.shadows)
        self._scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
        self._scene.flags[mujoco.mjtRndFlag.mjRND_SKYBOX] = 0
        self._opt = mujoco.MjvOption()
        self._opt.geomgroup[AGENT_GROUP] = 0
        self._cam = mujoco.MjvCamera()
        self._cam.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._cam.fixedcamid = house.camera_id
        self._viewport = mujoco.MjrRect(0, 0, self.width, self.height)
        self._rgb = np.empty((self.height, self.width, 3), dtype=np.uint8)
        self._seg = np.empty((self.height, self.width, 3), dtype=np.uint8)
        self._depth = np.empty((self.height, self.width), dtype=np.float32)
        extent = self.model.stat.extent
        self._near = float(self.model.vis.map.znear * extent)
        self._far = float(self.model.vis.map.zfar * extent)
        self._owner = house.geom_owner

    def render(self, data: mujoco.MjData) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(rgb uint8 HxWx3, depth float32 metres HxW, object ids int32 HxW)``."""
        self._gl.make_current()
        mujoco.mjv_updateScene(self.model, data, self._opt, None, self._cam,
                               mujoco.mjtCatBit.mjCAT_ALL, self._scene)
        mujoco.mjr_render(self._viewport, self._scene, self._con)
        mujoco.mjr_readPixels(self._rgb, self._depth, self._viewport, self._con)
        self._scene.flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = 1
        self._scene.flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = 1
        mujoco.mjr_render(self._viewport, self._scene, self._con)
        mujoco.mjr_readPixels(self._seg, None, self._viewport, self._con)
        self._scene.flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = 0
        self._scene.flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = 0
        rgb = np.flipud(self._rgb).copy()
        # The depth buffer holds normalised window depth; undo the projection to get z in metres.
        zbuf = np.flipud(self._depth).astype(np.float64)
        depth = self._near / (1.0 - zbuf * (1.0 - self._near / self._far))
        depth[zbuf >= 1.0] = 0.0  # nothing drawn there: unknown
        seg = self._ids(np.flipud(self._seg))
        return rgb, depth.astype(np.float32), seg

    def _ids(self, seg_rgb: np.ndarray) -> np.ndarray:
        # Segmentation colours encode the scene-geom index + 1; map that to the geom's object id.
        sid = (seg_rgb[..., 0].astype(np.int32) | (seg_rgb[..., 1].astype(np.int32) << 8)
               | (seg_rgb[..., 2].astype(np.int32) << 16)) - 1
        n = self._scene.ngeom
        lut = np.zeros(n + 1, dtype=np.int32)
        for k in range(n):
            g = self._scene.geoms[k]
            if g.objtype == mujoco.mjtObj.mjOBJ_GEOM and 0 <= g.objid < len(self._owner):
                lut[k] = self._owner[g.objid]
        sid = np.where((sid >= 0) & (sid < n), sid, n)
        return lut[sid]

    def close(self) -> None:
        if getattr(self, "_gl", None) is not None:
            self._con.free()
            self._gl.free()
            self._gl = None

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:
            pass
