"""The image codecs of a log's frames: what an image message's pixels are, whatever the
format version stores (a ``foxglove.RawImage`` since 1.1 for depth and 1.3 for RGB, a
``foxglove.CompressedImage`` PNG or a ROS 2 bag's JPEG before). The writer's side,
one raw image per frame, is :mod:`doraemon_replay.log.foxglove`.
"""

from __future__ import annotations

from typing import Any, cast

import cv2
import numpy as np

from doraemon_replay.log import foxglove as fx
from doraemon_replay.log.validate import DAMAGED, BadRecord


class BadImage(BadRecord, ValueError):
    """An image record whose pixels do not decode (exit 3); a ValueError too, as the image
    decoders raised before."""


_IMREAD_COLOR_RGB: int | None = getattr(cv2, "IMREAD_COLOR_RGB", None)  # OpenCV 4.10 on


def decode_compressed(data: bytes | memoryview, *, rgb: bool) -> np.ndarray:
    """The pixels of a ``foxglove.CompressedImage`` (a 1.0-1.2 log's PNG frames, a ROS 2
    bag's JPEG or PNG), decoded by OpenCV: with ``rgb``, 8-bit RGB (straight to RGB where
    OpenCV can, no BGR image and channel swap: a pass over the pixels less), else as stored."""
    buf = np.frombuffer(data, np.uint8)
    if rgb and _IMREAD_COLOR_RGB is not None:
        img = cv2.imdecode(buf, _IMREAD_COLOR_RGB)
    elif rgb:
        img = cv2.imdecode(buf, cv2.IMREAD_COLOR)
        img = None if img is None else cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    else:
        img = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED)
    if img is None:
        raise BadImage("an image does not decode" + DAMAGED)
    return cast("np.ndarray", img)


RAW_DTYPES: dict[str, tuple[str, int]] = {  # encoding -> (little-endian dtype, channels)
    "16UC1": ("<u2", 1), "mono16": ("<u2", 1), "mono8": ("u1", 1), "8UC1": ("u1", 1),
    "rgb8": ("u1", 3), "32FC1": ("<f4", 1),
}


def decode_raw(msg: Any) -> np.ndarray:
    """The pixels of a ``foxglove.RawImage`` (rows of ``step`` bytes), as a read-only view."""
    try:
        dtype, channels = RAW_DTYPES[msg.encoding]
    except KeyError:
        raise BadImage(f"raw image encoding {msg.encoding!r} is not one this toolkit "
                       "writes" + DAMAGED) from None
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    item = np.dtype(dtype).itemsize
    data = msg.data  # each read of a protobuf bytes field is a fresh copy of the pixels
    if step % item or step < w * channels * item or len(data) < step * h:
        raise BadImage(f"a {w}x{h} {msg.encoding} image holds {len(data)} bytes "
                       f"(row step {step})" + DAMAGED)
    arr = np.frombuffer(data, dtype=dtype, count=h * step // item).reshape(h, step // item)
    arr = arr[:, :w * channels]
    return arr.reshape(h, w, channels) if channels > 1 else arr


def image_pixels(msg: Any, *, rgb: bool = False) -> np.ndarray:
    """Pixels of an image message as the log stores them: a ``RawImage`` (a copy-free view;
    depth since 1.1, RGB since 1.3) or a ``CompressedImage`` (PNG or JPEG, decoded)."""
    if isinstance(msg, fx.RawImage):
        return decode_raw(msg)
    return decode_compressed(msg.data, rgb=rgb)
