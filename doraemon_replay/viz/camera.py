"""The camera stage: the frame with the candidate arrows, depth, segmentation, the 3D camera.

Entities (under the episode's prefix): ``camera/rgb`` with ``camera/rgb/arrows``
(the chosen arrow green and thick, the others red) and ``camera/rgb/labels``
(arrow 0, turn around, has no arrow to draw); ``camera/depth`` (millimetres,
colour-mapped); ``camera/segmentation``; ``world/camera`` (pose and pinhole).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from doraemon_replay.log import schema as topics
from doraemon_replay.numeric.quantize import DEPTH_SCALE_MM, depth_to_mm
from doraemon_replay.viz.bundles import StepBundle

CHOSEN = (40, 220, 60)
OTHER = (230, 40, 40)
MEDIA_TYPES = {"png": "image/png", "jpeg": "image/jpeg", "jpg": "image/jpeg"}


class CameraStage:
    def __init__(self, rr: Any, rec: Any, prefix: str) -> None:
        self.rr, self.rec, self.p = rr, rec, prefix

    def step(self, b: StepBundle) -> None:
        self._images(b)
        self._arrows(b)
        self._pinhole(b)

    def finish(self) -> None:
        """Nothing is kept across steps."""

    def _images(self, b: StepBundle) -> None:
        rr, rec, p, obs = self.rr, self.rec, self.p, b.observation
        rgb = b.images.get(topics.RGB)
        media = MEDIA_TYPES.get(str(getattr(rgb, "format", "")).lower())
        if rgb is not None and media is not None:
            rec.log(f"{p}camera/rgb", rr.EncodedImage(contents=rgb.data, media_type=media))
        elif obs is not None:
            rec.log(f"{p}camera/rgb", rr.Image(obs.rgb))
        if obs is None:
            return
        rec.log(f"{p}camera/depth", rr.DepthImage(depth_to_mm(obs.depth), meter=DEPTH_SCALE_MM,
                                                  colormap="turbo"))
        if obs.segmentation is not None:
            rec.log(f"{p}camera/segmentation", rr.SegmentationImage(
                np.clip(obs.segmentation, 0, 65535).astype(np.uint16)))

    def _arrows(self, b: StepBundle) -> None:
        rr, rec, p = self.rr, self.rec, self.p
        cal = b.images.get(topics.CALIBRATION)
        if cal is None:
            return
        w, h = int(cal.width), int(cal.height)
        s = b.record
        drawn = [(c, c.endpoint_px) for c in s.candidates or [] if c.endpoint_px]
        cands = [c for c, _ in drawn]
        chosen = s.chosen
        if cands:
            origin = [w / 2, h - 1]
            rec.log(f"{p}camera/rgb/arrows", rr.Arrows2D(
                origins=[origin] * len(cands),
                vectors=[[px[0] - origin[0], px[1] - origin[1]] for _, px in drawn],
                colors=[CHOSEN if c.id == chosen else OTHER for c in cands],
                radii=[max(1.5, w / 250) if c.id == chosen else max(0.8, w / 600)
                       for c in cands],
                labels=[str(c.id) for c in cands]))
        else:
            rec.log(f"{p}camera/rgb/arrows", rr.Clear(recursive=False))
        turn = chosen == 0
        rec.log(f"{p}camera/rgb/labels", rr.Points2D(
            [[0.06 * w, 0.93 * h]], radii=max(2.0, w / 100), labels=[
                "0 turn around" + (" (chosen)" if turn else "")],
            colors=CHOSEN if turn else (255, 255, 255)))

    def _pinhole(self, b: StepBundle) -> None:
        rr, rec, p = self.rr, self.rec, self.p
        cal = b.images.get(topics.CALIBRATION)
        cam = b.record.camera_pose
        if cal is None or cam is None:
            return
        k = list(cal.K)
        t = np.asarray(cam, np.float64).reshape(4, 4)
        rec.log(f"{p}world/camera", rr.Transform3D(translation=t[:3, 3], mat3x3=t[:3, :3]))
        rec.log(f"{p}world/camera", rr.Pinhole(
            image_from_camera=[[k[0], 0, k[2]], [0, k[4], k[5]], [0, 0, 1]],
            resolution=[int(cal.width), int(cal.height)], camera_xyz=rr.ViewCoordinates.RDF,
            image_plane_distance=0.6))
