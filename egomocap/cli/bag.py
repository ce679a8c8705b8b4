"""`egomocap bag make | play | record | convert | info` (:mod:`egomocap.bags`)."""

import json
import sys

from egomocap.bags.converting import convert_bag
from egomocap.bags.making import IMAGE_KINDS, make_bag
from egomocap.bags.node import parse_remaps, stop_on_signals
from egomocap.bags.playing import play_bag
from egomocap.bags.reading import STORAGES, bag_info
from egomocap.bags.recording import record_bag
from egomocap.cli.options import add_calibration_option, add_environments_option, add_model_option, environments_option
from egomocap.render.sequences import DEFAULT_RENDERER, RENDERERS
from egomocap.synth.dataset import FPS


def add_bag_commands(commands):
    bag = commands.add_parser("bag", help="make a demo bag from mocap; play a bag into the graph; record topics")
    actions = bag.add_subparsers(dest="bag_command", required=True, metavar="ACTION")

    make = actions.add_parser("make", help="mocap clip -> rosbag2 of fisheye images, SLAM odometry and ground truth")
    make.add_argument("--mocap", required=True, help="one mocap file (BVH, ASF/AMC, AMP npy)")
    make.add_argument("--out", required=True, help="the bag to write (a rosbag2 directory; must not exist)")
    add_calibration_option(make, "the camera the frames are rendered for")
    length = make.add_mutually_exclusive_group()
    length.add_argument("--seconds", type=float, help="only the first S seconds of the clip")
    length.add_argument("--max-frames", type=int, help="only the first N frames of the clip")
    make.add_argument("--storage", choices=tuple(STORAGES), default="sqlite3")
    make.add_argument("--images", choices=IMAGE_KINDS, default="png",
                      help="png: sensor_msgs/CompressedImage, lossless (default); raw: sensor_msgs/Image rgb8")
    make.add_argument("--seed", type=int, default=0, help="the eval's seed: scene, body look and SLAM noise")
    add_model_option(make, "the estimator whose input crop the frames are rendered at")
    make.add_argument("--renderer", choices=RENDERERS, default=DEFAULT_RENDERER,
                      help="an anny mesh posed from the mocap, or capsule bodies on its skeleton (as `egomocap eval`)")
    add_environments_option(make)
    make.set_defaults(run=_run_make)

    play = actions.add_parser("play", help="publish a bag's messages at their recorded timing")
    play.add_argument("bag", help="rosbag2 directory, a bare .mcap / .db3 file, or a ROS 1 .bag file")
    play.add_argument("--rate", type=float, default=1.0, help="speed factor (2: twice as fast)")
    play.add_argument("--remap", nargs="+", action="extend", default=[], metavar="FROM:=TO",
                      help="publish topic FROM on TO (FROM as the bag names it: a ROS 1 name without its "
                           "leading slash, or one ROS 2 does not allow, such as ORB-SLAM)")
    play.add_argument("--topics", nargs="+", action="extend", metavar="TOPIC", help="only these topics of the bag")
    play.add_argument("--wait-for-subscribers", type=float, default=0.0, metavar="SECONDS",
                      help="before the first message, wait up to this long for a subscriber on every topic")
    play.add_argument("--min-subscribers", type=int, default=1, metavar="N",
                      help="with --wait-for-subscribers: wait for N subscribers on every topic (default 1)")
    play.add_argument("--start-delay", type=float, default=0.0, metavar="SECONDS",
                      help="then wait this long before the first message")
    play.set_defaults(run=_run_play)

    record = actions.add_parser("record", help="record topics into a bag (log time = receive time)")
    record.add_argument("--out", required=True, help="the bag to write (must not exist)")
    record.add_argument("--storage", choices=tuple(STORAGES), default="sqlite3")
    record.add_argument("--duration", type=float, metavar="SECONDS", help="stop after this long")
    record.add_argument("--idle-stop", type=float, metavar="SECONDS",
                        help="stop once no message came for this long (after the first)")
    record.add_argument("topics", nargs="+", metavar="TOPIC")
    record.set_defaults(run=_run_record)

    convert = actions.add_parser("convert", help="a ROS 1 bag (or a rosbag2) -> a rosbag2, stamps and order kept")
    convert.add_argument("source", metavar="IN", help="ROS 1 .bag file, rosbag2 directory, or a bare .mcap / .db3 file")
    convert.add_argument("out", metavar="OUT", help="the rosbag2 to write (must not exist)")
    convert.add_argument("--storage", choices=tuple(STORAGES), default="sqlite3")
    convert.set_defaults(run=_run_convert)

    info = actions.add_parser("info", help="a bag's topics, counts, duration and what bag make put in it")
    info.add_argument("bag", help="rosbag2 directory, a bare .mcap / .db3 file, or a ROS 1 .bag file")
    info.add_argument("--json", action="store_true")
    info.set_defaults(run=_run_info)


def _run_make(args):
    max_frames = args.max_frames
    if args.seconds is not None:
        if not args.seconds > 0:
            raise ValueError(f"--seconds must be positive (got {args.seconds})")
        max_frames = max(1, int(round(args.seconds * FPS)))

    print(make_bag(args.mocap, args.out, args.calibration, max_frames, args.storage, args.images, args.seed,
                   args.model, args.renderer, environments_option(args.environments, args.renderer)).line())


def _warn(line):
    print(line, file=sys.stderr, flush=True)


def _run_play(args):
    remap = parse_remaps(args.remap)
    with stop_on_signals() as stop:
        report = play_bag(args.bag, args.rate, remap, args.topics, args.wait_for_subscribers, args.start_delay,
                          stop, warn=_warn, min_subscribers=args.min_subscribers)
    print("\n".join(report.lines(args.bag, args.rate)), flush=True)
    if report.error:
        print(f"egomocap bag play: error: {report.error}", file=sys.stderr)
        raise SystemExit(1)


def _run_record(args):
    with stop_on_signals() as stop:
        report = record_bag(args.out, args.topics, args.storage, args.duration, args.idle_stop, stop, warn=_warn)
    print("\n".join(report.lines(args.out)))


def _run_convert(args):
    print("\n".join(convert_bag(args.source, args.out, args.storage, warn=_warn).lines(args.source, args.out)))


def _run_info(args):
    info = bag_info(args.bag)
    if args.json:
        print(json.dumps({"path": str(info.path), "storage": info.storage, "message_count": info.message_count,
                          "start_ns": info.start_ns, "end_ns": info.end_ns, "duration_s": info.duration_s,
                          "topics": {t.name: {"type": t.msgtype, "count": t.count, "type_hash": t.type_hash}
                                     for t in info.topics.values()},
                          "made_by": info.made_by}, indent=2))
        return
    print(f"{info.path}: {info.storage}, {info.message_count} messages, {info.duration_s:.2f} s")
    for topic in info.topics.values():
        print(f"  {topic.name}: {topic.count} ({topic.msgtype})")
    if info.made_by:
        print("  made by: " + ", ".join(f"{k}={v}" for k, v in info.made_by.items()))
