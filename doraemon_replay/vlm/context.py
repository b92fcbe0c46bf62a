"""Structured request context from a frame: what the oracle reads instead of pixels.

Built from the simulator's ground truth (segmentation and the house's object
table) where it exists; a robot frame has no ``objects`` and the oracle then
says it cannot see.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from doraemon_replay.types import Observation


def frame_objects(obs: Observation, categories: dict[int, str], *,
                  min_pixels: int = 20) -> list[dict[str, Any]] | None:
    """Objects visible in the frame: id, category, pixels, centroid, near depth, world xy."""
    seg = obs.segmentation
    if seg is None:
        return None
    ids, counts = np.unique(seg, return_counts=True)
    out = []
    k = obs.intrinsics
    for oid, n in zip(ids.tolist(), counts.tolist(), strict=True):
        if oid == 0 or n < min_pixels or oid not in categories:
            continue
        v, u = np.nonzero(seg == oid)
        d = obs.depth[v, u].astype(np.float64)
        ok = d > 0
        if not np.any(ok):
            continue
        z = d[ok]
        pts = np.stack([(u[ok] - k.cx) / k.fx * z, (v[ok] - k.cy) / k.fy * z, z], axis=1)
        world = pts @ obs.t_world_camera[:3, :3].T + obs.t_world_camera[:3, 3]
        xy = np.median(world[:, :2], axis=0)
        out.append({
            "id": int(oid), "category": categories[oid], "pixels": int(n),
            "centroid_px": [round(float(u.mean()), 1), round(float(v.mean()), 1)],
            "near_depth_m": round(float(np.percentile(z, 10)), 3),
            "xy": [round(float(xy[0]), 3), round(float(xy[1]), 3)],
        })
    return out
