"""`egomocap`: the system's command-line tools.

Each subcommand exits non-zero with a one-line message naming the problem on bad input, never a
bare traceback (CONTRACT.md).
"""

import argparse
import faulthandler
import json
import math
import signal
import sys

import numpy as np

from egomocap.bags import add_bag_commands
from egomocap.bench import add_bench_command
from egomocap.data_fetch import add_data_commands
from egomocap.dataset import add_dataset_command
from egomocap.demo import add_demo_command
from egomocap.estimator_report import add_estimator_report_command
from egomocap.graph import add_launch_command
from egomocap.evaluate import add_eval_commands
from egomocap.export import add_export_command
from egomocap.prior_tools import add_prior_command
from egomocap.render.cli import add_render_command
from egomocap.soak import add_soak_command
from egomocap.train_estimator import add_train_estimator_command
from egomocap.train_prior import add_train_prior_command


class UsageError(Exception):
    """Bad input from the user: printed as one line, exit status 2."""


def _calibration(args):
    from ego_msgs_py.fisheye import FisheyeCamera

    cam = FisheyeCamera.from_file(args.file)
    angles = np.radians([0.0, 30.0, 60.0, 90.0])
    radii = cam.project(np.stack([np.sin(angles), np.zeros(4), np.cos(angles)], -1))[:, 0] - cam.cx
    # Round trip over a grid covering the image circle, as the camera tests do.
    u, v = np.meshgrid(np.arange(0.0, cam.width, 4.0), np.arange(0.0, cam.height, 4.0))
    pixels = np.stack([u.ravel(), v.ravel()], -1)
    pixels = pixels[cam.inside_circle(pixels)]
    round_trip = np.linalg.norm(cam.project(cam.unproject(pixels, np.ones(len(pixels)))) - pixels, axis=-1)
    summary = {
        "file": str(args.file),
        "name": cam.name,
        "size": [cam.width, cam.height],
        "center": [cam.cx, cam.cy],
        "image_circle_radius_px": cam.image_circle_radius,
        "field_of_view_deg": 2.0 * math.degrees(cam.max_angle),
        "radius_px_at_0_30_60_90_deg": [round(float(r), 3) for r in radii],
        "round_trip_max_px": float(round_trip.max()),
    }
    if args.json:
        print(json.dumps(summary, indent=2))
        return
    for key, value in summary.items():
        print(f"{key:30s} {value}")


def _export_estimator(args):
    from ego_pose_estimator.estimator import SHIPPED_MODEL, export_model
    from ego_pose_estimator.network import load_model

    path = export_model(load_model(SHIPPED_MODEL if args.model == "shipped" else args.model), args.out, args.format)
    print(path)


def build_parser():
    parser = argparse.ArgumentParser(prog="egomocap", description=__doc__.splitlines()[0])
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    calibration = commands.add_parser(
        "calibration", help="check an OCamCalib fisheye calibration and print its figures")
    calibration.add_argument("file", help="OCamCalib JSON calibration file")
    calibration.add_argument("--json", action="store_true", help="print the summary as JSON")
    calibration.set_defaults(run=_calibration)

    export = commands.add_parser("export-estimator",
                                 help="write our estimator as TorchScript or ONNX + its YAML (for other runtimes)")
    export.add_argument("--model", default="shipped", help="shipped or a .pt of train-estimator")
    export.add_argument("--format", choices=("onnx", "torchscript"), required=True)
    export.add_argument("--out", required=True, help="output folder")
    export.set_defaults(run=_export_estimator)

    add_data_commands(commands)
    add_dataset_command(commands)
    add_render_command(commands)
    add_train_prior_command(commands)
    add_train_estimator_command(commands)
    add_estimator_report_command(commands)
    add_prior_command(commands)
    add_eval_commands(commands)
    add_bench_command(commands)
    add_bag_commands(commands)
    add_export_command(commands)
    add_launch_command(commands)
    add_demo_command(commands)
    add_soak_command(commands)
    return parser


def main(argv=None):
    from ego_msgs_py.lifetime import answer_ctrl_c, die_with_parent

    die_with_parent()  # started by the demo, the bench or a test: end with it
    answer_ctrl_c()
    # `kill -USR1 PID` prints where each thread of a stuck run is (stderr, the process's own).
    faulthandler.register(signal.SIGUSR1, file=sys.__stderr__, all_threads=True)
    args = build_parser().parse_args(argv)
    try:
        return args.run(args) or 0
    except (UsageError, ValueError, OSError) as err:
        print(f"egomocap {args.command}: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
