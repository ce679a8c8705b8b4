"""`egomocap soak`: the demo bag replayed back to back (:mod:`egomocap.runs.soak`)."""

from egomocap.cli.options import add_calibration_option
from egomocap.runs.demo import DEMO_CLIP, DEMO_SECONDS
from egomocap.runs.soak import run_soak


def add_soak_command(commands):
    parser = commands.add_parser("soak", help="the demo bag replayed back to back through the node graph: memory, "
                                              "frames and latency over time")
    parser.add_argument("--minutes", type=float, required=True, help="how long to keep replaying")
    parser.add_argument("--out", default="soak_out", help="output folder (default soak_out/; must be new or empty)")
    parser.add_argument("--mocap", help=f"mocap clip (default: data/{DEMO_CLIP})")
    add_calibration_option(parser)
    parser.add_argument("--seconds", type=float, default=DEMO_SECONDS, help="how much of the clip one replay plays")
    parser.add_argument("--replays", type=int, help="stop after this many replays, if the minutes have not run out")
    parser.set_defaults(run=lambda args: run_soak(args.minutes, args.out, args.calibration, args.mocap,
                                                  args.seconds, args.replays) and None)
