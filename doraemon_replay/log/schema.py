"""Topics and schema versions of the log (the records and their JSON schemas:
:mod:`doraemon_replay.log.records`).

``SCHEMA_VERSION`` is ``MAJOR.MINOR``: a reader reads every older version and
every minor version of its major; a newer major is refused by name.
"""

from __future__ import annotations

SCHEMA_VERSION = "1.3"
# 1.1: depth and segmentation are foxglove.RawImage (16UC1) instead of 16-bit PNG in
# foxglove.CompressedImage; 1.0 logs keep reading (the reader goes by each channel's schema).
# 1.3: RGB (the camera's and a GOAT goal image) is foxglove.RawImage (rgb8) under the chunk's
# zstd instead of PNG in foxglove.CompressedImage: half the bytes, lossless, and no codec of
# our own. A log imported from a ROS 2 bag of compressed images keeps the bag's JPEG/PNG in
# CompressedImage on /camera/rgb. Older logs keep reading (OpenCV decodes their PNGs).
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


def major_of(version: str) -> int:
    try:
        return int(str(version).split(".")[0])
    except ValueError:
        return -1
