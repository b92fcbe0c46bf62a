"""What a detector would see in one image: the perception a request carries for the stand-in.

Computed from the frame alone (its segmentation, depth and colours) in one
vectorised pass: ``np.bincount`` over the instance ids gives each instance's
pixel area, centroid and mean colour, and one sort of ``(id, depth)`` gives
its near depth. The segmentation's ids are named by the detector's label
table (``labels``: id -> category, doorways included); nothing else about the
house enters: no plan, no position of anything out of view. A frame without
segmentation (a robot's) has no perception, and the stand-in then says it
cannot see.

The result is plain JSON-able data, so a request built in another process
(no simulator, no house) carries the same perception and gets the same answer.
"""

from __future__ import annotations

import colorsys
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

MIN_PIXELS = 20
NEAR_PERCENTILE = 0.10
DOORWAY = "doorway"

# Named colours by hue band (degrees), used when the colour is saturated and bright enough.
_HUES: tuple[tuple[float, str], ...] = (
    (15.0, "red"), (40.0, "orange"), (70.0, "yellow"), (165.0, "green"), (195.0, "cyan"),
    (255.0, "blue"), (290.0, "purple"), (335.0, "pink"), (360.0, "red"),
)


def colour_name(rgb: Sequence[float]) -> str:
    """A plain colour word for a mean RGB colour in 0..255 (what a person would say)."""
    r, g, b = (min(max(float(c) / 255.0, 0.0), 1.0) for c in rgb)
    h, s, v = colorsys.rgb_to_hsv(r, g, b)
    if v < 0.18:
        return "black"
    if s < 0.18:
        return "white" if v > 0.8 else "grey"
    deg = h * 360.0
    if 15.0 <= deg < 50.0 and v < 0.65:
        return "brown"
    if 20.0 <= deg < 60.0 and s < 0.45 and v >= 0.65:
        return "beige"
    return next(name for limit, name in _HUES if deg < limit)


def perceive(rgb: np.ndarray, depth: np.ndarray, segmentation: np.ndarray | None,
             labels: Mapping[int, str], *, min_pixels: int = MIN_PIXELS) -> dict[str, Any] | None:
    """The instances a detector finds in one frame, largest first; ``None`` without
    segmentation.

    Each instance: ``id`` (the segmentation id), ``category``, ``color`` (a colour word
    from the instance's mean pixel colour), ``pixels``, ``centroid_px`` ([u, v]),
    ``near_depth_m`` (the 10th percentile of its valid depths, 0 when none is valid).
    """
    if segmentation is None:
        return None
    seg = np.asarray(segmentation).ravel().astype(np.int64)
    h, w = np.asarray(segmentation).shape[:2]
    if seg.size == 0:
        return {"width": int(w), "height": int(h), "objects": []}
    n = int(seg.max()) + 1
    counts = np.bincount(seg, minlength=n)
    keep = [i for i in np.flatnonzero(counts >= min_pixels).tolist() if i != 0 and i in labels]
    if not keep:
        return {"width": int(w), "height": int(h), "objects": []}
    flat_u = np.tile(np.arange(w, dtype=np.float64), h)
    flat_v = np.repeat(np.arange(h, dtype=np.float64), w)
    su = np.bincount(seg, weights=flat_u, minlength=n)
    sv = np.bincount(seg, weights=flat_v, minlength=n)
    colours = np.asarray(rgb).reshape(-1, 3).astype(np.float64)
    sums = np.stack([np.bincount(seg, weights=colours[:, c], minlength=n) for c in range(3)], axis=1)
    # Near depth: sort valid pixels by (id, depth) once and read each id's percentile.
    d = np.asarray(depth, dtype=np.float64).ravel()
    valid = d > 0
    ids_v = seg[valid]
    d_v = d[valid]
    order = np.lexsort((d_v, ids_v))
    ids_sorted, d_sorted = ids_v[order], d_v[order]
    starts = np.searchsorted(ids_sorted, keep, side="left")
    ends = np.searchsorted(ids_sorted, keep, side="right")
    objects: list[dict[str, Any]] = []  # the JSON the stand-in and the log read
    for k, oid in enumerate(keep):
        c = int(counts[oid])
        lo, hi = int(starts[k]), int(ends[k])
        near = float(d_sorted[lo + int(NEAR_PERCENTILE * (hi - lo - 1))]) if hi > lo else 0.0
        objects.append({
            "id": int(oid), "category": str(labels[oid]),
            "color": colour_name(sums[oid] / c), "pixels": c,
            "centroid_px": [round(float(su[oid] / c), 1), round(float(sv[oid] / c), 1)],
            "near_depth_m": round(near, 3),
        })
    objects.sort(key=lambda o: (-o["pixels"], o["id"]))
    return {"width": int(w), "height": int(h), "objects": objects}


def with_arrows(perception: dict[str, Any] | None,
                labels_px: Sequence[tuple[int, tuple[float, float]]]) -> dict[str, Any] | None:
    """The same perception plus where each drawn arrow's numbered label sits in the image
    (an annotated Exec image: a VLM reads the numbers off the picture)."""
    if perception is None:
        return None
    return {**perception, "arrows": [{"id": int(i), "label_px": [round(float(x), 1),
                                                                 round(float(y), 1)]}
                                     for i, (x, y) in labels_px]}
