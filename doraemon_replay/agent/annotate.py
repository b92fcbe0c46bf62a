"""Drawing the numbered arrows on the camera frame (what Exec-VLM sees)."""

from __future__ import annotations

from collections.abc import Sequence
from functools import lru_cache

import cv2
import numpy as np

from doraemon_replay.agent.proposer import Candidate

_RED = (220, 40, 40)
_WHITE = (255, 255, 255)
_BLACK = (0, 0, 0)


def _radius(w: int) -> int:
    return max(6, int(round(w * 0.022)))


def label_positions(candidates: Sequence[Candidate], shape: tuple[int, ...]
                    ) -> list[tuple[int, tuple[int, int]]]:
    """Where each candidate's numbered circle is drawn (pixel centre), in drawing order;
    candidates without a projection are not drawn."""
    h, w = shape[:2]
    radius = _radius(w)
    out = []
    for c in candidates:
        if c.kind == "turn_around":
            out.append((c.id, (radius + 4, h - radius - 4)))
        elif c.endpoint_px is not None:
            out.append((c.id, (int(round(min(max(c.endpoint_px[0], radius), w - 1 - radius))),
                               int(round(min(max(c.endpoint_px[1], radius), h - 1 - radius))))))
    return out


@lru_cache(maxsize=256)
def _text_size(label: str, scale: float, thick: int) -> tuple[int, int]:
    """A label's width and height as drawn (the same few labels every step)."""
    (tw, th), _ = cv2.getTextSize(label, cv2.FONT_HERSHEY_SIMPLEX, scale, thick)
    return int(tw), int(th)


def annotate(rgb: np.ndarray, candidates: Sequence[Candidate]) -> np.ndarray:
    """A copy of the RGB frame with each candidate's arrow, numbered circle, and action 0."""
    img = np.array(rgb, order="C")  # always a copy: the frame itself is never drawn on
    h, w = img.shape[:2]
    radius = _radius(w)
    scale = radius / 14.0
    thick = max(1, int(round(w / 320)))
    base = (w // 2, h - 1)
    kinds = {c.id: c.kind for c in candidates}
    for cid, centre in label_positions(candidates, img.shape):
        if kinds[cid] != "turn_around":
            cv2.arrowedLine(img, base, centre, _RED, thick, line_type=cv2.LINE_8, tipLength=0.04)
        cv2.circle(img, centre, radius, _WHITE, -1, lineType=cv2.LINE_8)
        cv2.circle(img, centre, radius, _RED, thick, lineType=cv2.LINE_8)
        label = str(cid)
        tw, th = _text_size(label, scale, thick)
        cv2.putText(img, label, (centre[0] - tw // 2, centre[1] + th // 2),
                    cv2.FONT_HERSHEY_SIMPLEX, scale, _BLACK, thick, cv2.LINE_8)
    return img
