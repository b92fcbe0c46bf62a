"""Encoding request images for the wire (PNG, lossless); keys hash decoded pixels, not these bytes."""

from __future__ import annotations

import base64

import cv2
import numpy as np


def png_bytes(rgb: np.ndarray) -> bytes:
    arr = np.ascontiguousarray(rgb)
    if arr.ndim == 3 and arr.shape[2] == 3:
        arr = arr[..., ::-1]  # OpenCV writes BGR
    ok, buf = cv2.imencode(".png", arr, [cv2.IMWRITE_PNG_COMPRESSION, 3])
    if not ok:
        raise ValueError("could not PNG-encode a request image")
    return buf.tobytes()


def data_url(rgb: np.ndarray) -> str:
    return "data:image/png;base64," + base64.b64encode(png_bytes(rgb)).decode("ascii")
