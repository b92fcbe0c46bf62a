"""Import a ROS 2 bag (sqlite3 .db3 or MCAP) as a log of ours, so eval, view and replay work on it.

Example:

    doraemon import-ros2 ../shared/data/ros2/nav2_turtlebot.mcap --out nav2.mcap
    doraemon import-ros2 robot.db3 --out robot.mcap                 # a bare .db3, no metadata.yaml
    doraemon import-ros2 my_bag/ --out run.mcap --every-meters 0.5 --task chair
    doraemon import-ros2 bag.mcap --out run.mcap --on-image --rgb-topic /camera/color/image_raw

BAG is a .db3 or .mcap file or a bag folder (with metadata.yaml: its split
files in its order; without: the folder's .db3 or .mcap splits by name).
Topics are chosen by message type (Odometry, else the TF chain map/odom ->
base_link/base_footprint with /tf_static latched for the whole bag, else
PoseStamped / PoseWithCovarianceStamped; Image or CompressedImage for RGB and
16UC1 / 32FC1 depth; CameraInfo), or named with the topic flags; the frames
with --world-frame / --base-frame. Custom message types are skipped with a
count. Bags that carry no message definitions (Humble) are decoded with the
standard types of the distribution the bag names (else Humble; --ros-distro).
Time is the header stamp by default (a stamp of zero takes the log time;
--time log for the bag's log time throughout). Steps: every --every-seconds
(default 1.0), every --every-meters / --every-radians, or --on-image; each
step's `moved` integrates the full-rate poses, so the path length does not
depend on the choice (at most 1,000,000 steps). No success or SPL unless you
name a --goal X,Y. Numeric flags are finite and in range (a usage error
otherwise): --every-seconds 0.001 to 86400, --every-meters and --goal-radius
above 0 and at most 1e6, --every-radians above 0 and at most 2 pi, --goal
within 1e6 m.

Samples no log may hold (a NaN or infinite pose, coordinates beyond 1e6 m,
a time before 0 or past int64, a CameraInfo that is no camera's, an image
that does not decode) are left out and counted: in the summary line and in
the log's metadata (provenance.skipped, with a note naming the first). A bag
whose values would still put a record out of the log's ranges (a path of
more than 1e8 m, a step of more than 1e6 m) is refused with exit 3 naming
the topic and time, and nothing is written: every log the importer writes is
one that eval, doctor and replay accept.
"""

from __future__ import annotations

import argparse
import math

from doraemon_replay.cli.common import add_debug_flag, finite_float, float_in
from doraemon_replay.errors import InputError, UsageError
from doraemon_replay.files.outputs import check_output
from doraemon_replay.log.records import MAX_COORD
from recorders.ros2_bag import DISTROS

MIN_EVERY_S = 0.001  # a step a millisecond: finer than any pose topic a robot publishes
MAX_EVERY_S = 86_400.0


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("bag", metavar="BAG", help="a .db3 or .mcap bag file, or a bag folder")
    p.add_argument("--out", required=True, metavar="LOG")
    p.add_argument("--pose-topic", default=None)
    p.add_argument("--rgb-topic", default=None)
    p.add_argument("--depth-topic", default=None)
    p.add_argument("--camera-info-topic", default=None)
    p.add_argument("--time", choices=["header", "log"], default="header",
                   help="header stamps (default) or the bag's log time")
    group = p.add_mutually_exclusive_group()
    group.add_argument("--every-seconds", type=float_in(MIN_EVERY_S, MAX_EVERY_S), default=None,
                       metavar="S", help=f"a step every S seconds (default 1; {MIN_EVERY_S:g} "
                                         f"to {MAX_EVERY_S:g})")
    group.add_argument("--every-meters", type=float_in(0.0, MAX_COORD, low_open=True),
                       default=None, metavar="M",
                       help=f"a step every M metres (above 0, at most {MAX_COORD:g})")
    group.add_argument("--on-image", action="store_true", help="a step per RGB image")
    p.add_argument("--every-radians", type=float_in(0.0, math.tau, low_open=True), default=0.5,
                   metavar="R", help="with --every-meters: also step after turning this much "
                                     "(default 0.5; above 0, at most 2 pi)")
    p.add_argument("--world-frame", default=None, help="TF world frame (default: map, else odom)")
    p.add_argument("--base-frame", default=None,
                   help="TF base frame (default: base_link, else base_footprint)")
    p.add_argument("--ros-distro", default=None, choices=list(DISTROS),
                   help="standard message types for a bag without definitions (default: the "
                        "bag's own distribution, else humble)")
    p.add_argument("--task", default=None, metavar="CATEGORY", help="the target, if any")
    p.add_argument("--goal", default=None, metavar="X,Y", help="a goal position for success/SPL")
    p.add_argument("--goal-radius", type=float_in(0.0, MAX_COORD, low_open=True), default=0.5,
                   metavar="M", help="success within this distance of --goal (default 0.5)")
    p.add_argument("--force", action="store_true")
    add_debug_flag(p)


def run(args: argparse.Namespace) -> int:
    from recorders.ros2_import import import_bag
    from recorders.ros2_options import ImportOptions

    goal = None
    if args.goal is not None:
        try:
            gx, gy = (finite_float(v, low=-MAX_COORD, high=MAX_COORD)
                      for v in args.goal.split(","))
        except (ValueError, argparse.ArgumentTypeError):
            raise UsageError(f"--goal expects X,Y in metres, two finite numbers within "
                             f"{MAX_COORD:g} m, got {args.goal!r}") from None
        goal = (gx, gy)
    check_output(args.out, force=args.force, inputs=[args.bag])
    _refuse_our_own_log(args.bag)
    policy = "image" if args.on_image else "distance" if args.every_meters else "seconds"
    opt = ImportOptions(pose_topic=args.pose_topic, rgb_topic=args.rgb_topic,
                        depth_topic=args.depth_topic, info_topic=args.camera_info_topic,
                        time_source=args.time, policy=policy, every_s=args.every_seconds or 1.0,
                        every_m=args.every_meters or 0.5, every_rad=args.every_radians,
                        world_frame=args.world_frame, base_frame=args.base_frame,
                        ros_distro=args.ros_distro, task=args.task, goal=goal,
                        goal_radius=args.goal_radius)
    summary = import_bag(args.bag, args.out, opt, force=args.force)
    print(f"  {'storage':<12} {summary.storage}, types of {summary.distro}")
    for role, topic in summary.topics.items():
        print(f"  {role:<12} {topic}")
    world, base = summary.frames
    print(f"  {'frames':<12} {world} -> {base or '(the pose names no base frame)'}")
    for note in summary.notes:
        print(f"note: {note}")
    skipped = ", ".join(f"{v} {k.replace('_', ' ')}" for k, v in summary.skipped.items() if v)
    print(f"imported {summary.steps} steps, path {summary.path_length:.2f} m -> {summary.out}"
          + (f" (skipped: {skipped})" if skipped else ""))
    return 0


def _refuse_our_own_log(bag: str) -> None:
    """A log of ours is not a bag: say so instead of failing inside the bag reader."""
    from pathlib import Path

    from doraemon_replay.log.errors import LogError
    from doraemon_replay.log.reader import EpisodeLog

    if not Path(bag).is_file():
        return
    try:
        EpisodeLog(bag, validate=False).close()
    except LogError:
        return  # not ours (a bag, or something the importer will name)
    raise InputError(f"{bag} is already a doraemon-replay log (one of our own logs), not a "
                     "ROS 2 bag: use it directly with eval, view or replay (accepted: a rosbag2 "
                     ".db3 (sqlite3) or .mcap file, or a bag folder)")
