"""Topics and schema versions of the log (the records and their JSON schemas:
:mod:`doraemon_replay.log.records`).

``SCHEMA_VERSION`` is ``MAJOR.MINOR``, two integers: a reader reads every
version up to its own (1.0 to ``SCHEMA_VERSION``) and refuses, by name, a newer
one (a newer minor too: a reader cannot know what that minor added) and any
text that is not two integers (:func:`version_problem`).
"""

from __future__ import annotations

import re

SCHEMA_VERSION = "1.4"
# 1.1: depth and segmentation are foxglove.RawImage (16UC1) instead of 16-bit PNG in
# foxglove.CompressedImage; 1.0 logs keep reading (the reader goes by each channel's schema).
# 1.3: RGB (the camera's and a GOAT goal image) is foxglove.RawImage (rgb8) under the chunk's
# zstd instead of PNG in foxglove.CompressedImage: half the bytes, lossless, and no codec of
# our own. A log imported from a ROS 2 bag of compressed images keeps the bag's JPEG/PNG in
# CompressedImage on /camera/rgb. Older logs keep reading (OpenCV decodes their PNGs).
# 1.4: a step record holds the decision's summary (action, candidates, chosen, stop_votes,
# precision_mode, stuck, retrieval) only in its decision, no longer a copy beside it too; older
# steps keep reading, their own keys kept as read (StepRecord's properties give the same values).
SCHEMA_MAJOR = 1
PROFILE = ""  # our logs use standard schemas (protobuf) and JSON; no MCAP profile
METADATA_NAME = "doraemon.episode"

RGB = "/camera/rgb"
DEPTH = "/camera/depth"
SEGMENTATION = "/camera/segmentation"
CALIBRATION = "/camera/calibration"
TF = "/tf"
POSE = "/pose"
SCENE = "/scene"
LOG = "/log"
STEP = "/doraemon/step"
VLM = "/doraemon/vlm"
MEMORY = "/doraemon/memory"
EMBEDDING = "/doraemon/embedding"
EPISODE = "/doraemon/episode"
TIMING = "/doraemon/timing"
SUBGOAL = "/doraemon/subgoal"  # GOAT: one record per subgoal, at its end
SUBGOAL_IMAGE = "/doraemon/subgoal/image"  # GOAT: an image goal's frame, at its subgoal's start

FRAME_WORLD = "world"
FRAME_BASE = "base_link"
FRAME_CAMERA = "camera"

PROTOBUF_TOPICS: dict[str, str] = {
    RGB: "foxglove.RawImage", DEPTH: "foxglove.RawImage",
    SEGMENTATION: "foxglove.RawImage", CALIBRATION: "foxglove.CameraCalibration",
    TF: "foxglove.FrameTransforms", POSE: "foxglove.PoseInFrame", SCENE: "foxglove.SceneUpdate",
    LOG: "foxglove.Log", SUBGOAL_IMAGE: "foxglove.RawImage",
}


_VERSION = re.compile(r"(0|[1-9][0-9]{0,8})\.(0|[1-9][0-9]{0,8})")


def parse_version(text: object) -> tuple[int, int] | None:
    """``"1.2"`` -> ``(1, 2)``; None for anything else (``1``, ``1.2.3``, ``-1.0``, ``NaN``, ...)."""
    match = _VERSION.fullmatch(text) if isinstance(text, str) else None
    return None if match is None else (int(match[1]), int(match[2]))


# What this reader reads, fixed when the module loads (a test that patches SCHEMA_VERSION to
# write a newer log must not make the reader accept it).
READS = parse_version(SCHEMA_VERSION) or (SCHEMA_MAJOR, 0)
OLDEST = (1, 0)


def version_problem(text: object) -> tuple[str, str] | None:
    """``("newer"|"unknown", why)`` when a log of schema ``text`` cannot be read, else None."""
    version = parse_version(text)
    if version is None:
        shown = "no schema_version" if text is None else f"schema_version {text!r}"
        return "unknown", f"{shown} is not MAJOR.MINOR (two integers, as {SCHEMA_VERSION!r})"
    if version > READS:
        return "newer", f"log schema {text} is newer than this toolkit reads ({SCHEMA_VERSION})"
    if version < OLDEST:
        return "unknown", (f"log schema {text} is unknown (this toolkit reads "
                           f"{OLDEST[0]}.{OLDEST[1]} to {SCHEMA_VERSION})")
    return None
