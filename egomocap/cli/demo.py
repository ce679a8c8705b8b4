"""`egomocap demo`: the whole system on a held-out clip (:mod:`egomocap.runs.demo`)."""

from egomocap.cli.options import add_calibration_option
from egomocap.runs.demo import DEMO_CLIP, DEMO_SECONDS, run_demo


def add_demo_command(commands):
    parser = commands.add_parser("demo", help="bag make -> node graph -> play -> record -> metrics, on the demo clip")
    parser.add_argument("--out", default="demo_out", help="output folder (default demo_out/; must be new or empty)")
    parser.add_argument("--mocap", help=f"mocap clip (default: data/{DEMO_CLIP}, a held-out test clip)")
    add_calibration_option(parser)
    parser.add_argument("--seconds", type=float, default=DEMO_SECONDS, help="how much of the clip (default 20)")
    parser.set_defaults(run=lambda args: run_demo(args.out, args.mocap, args.calibration, args.seconds) and None)
