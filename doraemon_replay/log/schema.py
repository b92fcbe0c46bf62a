"""Topics, schema versions and the JSON schemas of our own records.

``SCHEMA_VERSION`` is ``MAJOR.MINOR``: a reader reads every older version and
every minor version of its major; a newer major is refused by name.
"""

from __future__ import annotations

import json
from typing import Any

SCHEMA_VERSION = "1.2"
# 1.1: depth and segmentation are foxglove.RawImage (16UC1) instead of 16-bit PNG in
# foxglove.CompressedImage; 1.0 logs keep reading (the reader goes by each channel's schema).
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
    RGB: "foxglove.CompressedImage", DEPTH: "foxglove.RawImage",
    SEGMENTATION: "foxglove.RawImage", CALIBRATION: "foxglove.CameraCalibration",
    TF: "foxglove.FrameTransforms", POSE: "foxglove.PoseInFrame", SCENE: "foxglove.SceneUpdate",
    LOG: "foxglove.Log", SUBGOAL_IMAGE: "foxglove.CompressedImage",
}

_POSE = {"type": "object", "properties": {k: {"type": "number"} for k in ("x", "y", "z", "yaw")},
         "required": ["x", "y", "z", "yaw"]}
_NULLABLE_POSE = {"anyOf": [_POSE, {"type": "null"}]}

JSON_SCHEMAS: dict[str, dict[str, Any]] = {
    STEP: {
        "title": "doraemon.Step", "type": "object",
        "description": "One agent step: the pose the observation was taken from, the decision, "
                       "and what the world did with it. Metres, radians (counter-clockwise), "
                       "sim-time nanoseconds.",
        "properties": {
            "step": {"type": "integer"}, "t_ns": {"type": "integer"},
            "pose": _POSE, "pose_after": _NULLABLE_POSE,
            "moved": {"type": ["number", "null"]},
            "action": {"anyOf": [{"type": "null"}, {"type": "object", "properties": {
                "type": {"enum": ["move", "turn_around", "stop", "escape"]},
                "r": {"type": "number"}, "theta": {"type": "number"}}}]},
            "candidates": {"type": ["array", "null"]}, "chosen": {"type": ["integer", "null"]},
            "stop_votes": {"type": ["array", "null"]}, "precision_mode": {"type": ["boolean", "null"]},
            "stuck": {"type": ["object", "null"]}, "retrieval": {"type": ["object", "null"]},
            "camera_pose": {"type": ["array", "null"], "description": "4x4 world-from-camera, "
                            "row-major, OpenCV axes (x right, y down, z forward)"},
            "decision": {"type": ["object", "null"],
                         "description": "the agent's full Decision (replay compares it)"},
        },
        "required": ["step", "t_ns", "pose"],
    },
    VLM: {"title": "doraemon.VlmRecord", "type": "object",
          "description": "One VLM request as it was answered; this stream is the replay cache.",
          "properties": {"step": {"type": ["integer", "null"]},
                         "role": {"enum": ["decompose", "exec", "stop", "caption"]},
                         "model": {"type": "string"}, "key": {"type": "string"},
                         "prompt": {"type": "string"}, "answer": {"type": "string"},
                         "tokens": {"type": "object"}, "latency_ms": {"type": ["number", "null"]},
                         "source": {"enum": ["live", "cache", "standin", "oracle"]},
                         "injected": {"type": "array", "description": "errors the stand-in's "
                                      "error model injected into this answer (kind, detail)"}},
          "required": ["role", "model", "key", "prompt", "answer", "source"]},
    MEMORY: {"title": "doraemon.Memory", "type": "object",
             "description": "A memory node added (kind=node) or a hierarchy rebuild (kind=rebuild)",
             "properties": {"kind": {"enum": ["node", "rebuild"]}, "step": {"type": "integer"}},
             "required": ["kind", "step"]},
    EMBEDDING: {"title": "doraemon.Embedding", "type": "object",
                "description": "A node's embedding, exact: little-endian float32, base64",
                "properties": {"node": {"type": "integer"}, "dim": {"type": "integer"},
                               "dtype": {"const": "float32"}, "data_b64": {"type": "string"}},
                "required": ["node", "dim", "dtype", "data_b64"]},
    EPISODE: {"title": "doraemon.Episode", "type": "object",
              "description": "Once, at the end of the episode.",
              "properties": {"success": {"type": ["boolean", "null"]},
                             "spl": {"type": ["number", "null"]},
                             "path_length": {"type": "number"},
                             "geodesic_distance": {"type": ["number", "null"]},
                             "steps": {"type": "integer"}, "stop_reason": {"type": "string"},
                             "target": {"type": ["string", "null"]}, "final_pose": _NULLABLE_POSE},
              "required": ["steps", "stop_reason", "path_length"]},
    SUBGOAL: {"title": "doraemon.Subgoal", "type": "object",
              "description": "GOAT: one subgoal of a lifelong episode, written when it ends. "
                             "start_step..end_step are its steps (end exclusive); "
                             "geodesic_distance is from its start pose.",
              "properties": {"index": {"type": "integer"},
                             "kind": {"enum": ["category", "language", "image"]},
                             "goal": {"type": "string"}, "category": {"type": "string"},
                             "object_ids": {"type": "array"},
                             "start_step": {"type": "integer"}, "end_step": {"type": "integer"},
                             "outcome": {"type": "string"},
                             "success": {"type": ["boolean", "null"]},
                             "spl": {"type": ["number", "null"]},
                             "geodesic_distance": {"type": ["number", "null"]},
                             "path_length": {"type": "number"}, "start_pose": _POSE},
              "required": ["index", "kind", "goal", "start_step", "end_step", "outcome"]},
    TIMING: {"title": "doraemon.Timing", "type": "object",
             "description": "Optional wall-clock timings (--timing); replay ignores them"},
}


def schema_bytes(topic: str) -> bytes:
    return json.dumps(JSON_SCHEMAS[topic], sort_keys=True).encode()


def major_of(version: str) -> int:
    try:
        return int(str(version).split(".")[0])
    except ValueError:
        return -1
