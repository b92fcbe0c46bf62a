"""Observations as a log holds them: depth in whole millimetres (16-bit), RGB as stored.

The recorder hands the agent this version of every frame, so a live run and
its replay feed the agent bit-identical inputs.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from doraemon_replay.types import Observation

DEPTH_SCALE_MM = 1000.0
MAX_DEPTH_MM = 65535


def depth_to_mm(depth: np.ndarray) -> np.ndarray:
    """Metres (float) to ``uint16`` millimetres; unknown (0, NaN, inf, negative) becomes 0."""
    d = np.asarray(depth)
    if d.dtype != np.float32 and d.dtype != np.float64:
        d = d.astype(np.float64)
    # In place, in float64 as before: the product of float32 input cast exactly, then
    # rounded; a pixel that is not a positive finite number is 0 (NaN compares false), and
    # the valid ones are >= 0 already, so only the upper clip is left.
    mm = np.multiply(d, DEPTH_SCALE_MM, dtype=np.float64)
    np.rint(mm, out=mm)
    mm[~((d > 0) & (d < np.inf))] = 0.0
    np.minimum(mm, MAX_DEPTH_MM, out=mm)
    out: np.ndarray = mm.astype(np.uint16)
    return out


def mm_to_depth(mm: np.ndarray) -> np.ndarray:
    """Millimetres to metres, in float32: each value cast to float32 (exact for 16 bits) and
    divided by 1000 in float32, as before, but in one pass with no temporary arrays (checked
    bit for bit against the old two-step form over every 16-bit value)."""
    out: np.ndarray = np.divide(np.asarray(mm), np.float32(DEPTH_SCALE_MM), dtype=np.float32)
    return out


# ``Observation.extras`` key of an as_logged frame: (its depth array, those pixels in mm).
DEPTH_MM = "depth_mm"


def as_logged(obs: Observation) -> Observation:
    """The observation with depth quantised exactly as the log stores it; its millimetres
    ride along in ``extras`` so the log writer need not quantise the frame a second time."""
    mm = depth_to_mm(obs.depth)
    depth = mm_to_depth(mm)
    return dataclasses.replace(obs, depth=depth, extras={**obs.extras, DEPTH_MM: (depth, mm)})


def logged_mm(obs: Observation) -> np.ndarray:
    """``depth_to_mm(obs.depth)``: the millimetres :func:`as_logged` kept when ``obs.depth``
    is still the very array it made (every ``k`` in 0..65535 survives
    ``depth_to_mm(mm_to_depth(k))`` unchanged, so the two are the same pixels)."""
    kept = obs.extras.get(DEPTH_MM)
    if isinstance(kept, tuple) and len(kept) == 2 and kept[0] is obs.depth:
        mm: np.ndarray = kept[1]
        return mm
    return depth_to_mm(obs.depth)
