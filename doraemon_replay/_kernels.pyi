"""The compiled kernels (``_kernels.c``); see :mod:`doraemon_replay.compiled`."""

from typing import Any

import numpy as np

_Buffer = np.ndarray[Any, Any] | bytes | bytearray | memoryview  # C-contiguous, as the C reads

def close_pairs(floor_xy: _Buffer, obstacles_xy: _Buffer, d0: _Buffer, d1: _Buffer,
                first: float, step: float, radius: float, /) -> tuple[bytes, bytes, bytes]: ...
def unproject(depth: _Buffer, height: int, width: int, stride: int, ru: _Buffer, rv: _Buffer,
              cam: _Buffer, /) -> int: ...
def split_ground(rot: _Buffer, t0: float, t1: float, t2: float, x: float, y: float, z: float,
                 cos: float, sin: float, tol: float, top: float, out: _Buffer, /
                 ) -> tuple[int, int]: ...
def mm_points(depth_mm: _Buffer, height: int, width: int, stride: int, rx: _Buffer, ry: _Buffer,
              metres: _Buffer, usable: _Buffer, pts: _Buffer, /) -> int: ...
def cell_keys(xy: _Buffer, t0: float, t1: float, grid: float, /) -> bytes | None: ...
