"""ROS 2 import throughput on a generated bag: 640x480 RGB + depth at 15 Hz for 60 s."""

from __future__ import annotations

import shutil
import tempfile
import time
from pathlib import Path

from recorders.ros2_import import ImportOptions, import_bag
from tests.ros2_bags import write_image_bag


def run() -> dict[str, tuple[float, str]]:
    tmp = Path(tempfile.mkdtemp())
    try:
        bag = tmp / "bag.mcap"
        truth = write_image_bag(bag, seconds=60.0, hz=15.0, width=640, height=480)
        from mcap.reader import make_reader

        with bag.open("rb") as fh:
            stats = make_reader(fh).get_summary().statistics
        n_msgs = stats.message_count
        size_mb = bag.stat().st_size / 1e6
        t0 = time.perf_counter()
        summary = import_bag(bag, tmp / "log.mcap", ImportOptions(policy="image"))
        dt = time.perf_counter() - t0
        assert summary.steps == truth["images"]
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return {"ros2_import_messages_per_s": (n_msgs / dt, "msg/s"),
            "ros2_import_mb_per_s": (size_mb / dt, "MB/s"),
            "ros2_import_bag_mb": (size_mb, "MB"), "ros2_import_s": (dt, "s")}
