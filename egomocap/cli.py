"""`egomocap`: the system's command-line tools.

Each subcommand exits non-zero with a one-line message naming the problem on bad input, never a
bare traceback (CONTRACT.md).
"""

import argparse
import faulthandler
import json
import signal
import sys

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
    from ego_msgs_py.calibration_files import load_camera
    from egomocap.calibration_check import calibration_figures, write_calibration_check

    if (args.image is None) != (args.out is None):
        raise UsageError("--image FRAME and --out PNG go together")
    camera = load_camera(args.file)
    figures = calibration_figures(camera, args.file)
    if args.image is not None:
        figures["check_image"] = str(write_calibration_check(camera, args.image, args.out, title=str(args.file)))
    if args.json:
        print(json.dumps(figures, indent=2))
        return
    for key, value in figures.items():
        print(f"{key:30s} {value}")


def _calibrate(args):
    from egomocap.calibrate import Board, calibrate

    report = calibrate(args.inputs, Board.parse(args.board, args.square), args.out, topic=args.topic)
    print("\n".join(report.lines()))


def _export_estimator(args):
    from ego_pose_estimator.estimator import SHIPPED_MODEL, export_model
    from ego_pose_estimator.network import load_model

    path = export_model(load_model(SHIPPED_MODEL if args.model == "shipped" else args.model), args.out, args.format)
    print(path)


def build_parser():
    parser = argparse.ArgumentParser(prog="egomocap", description=__doc__.splitlines()[0])
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    calibration = commands.add_parser(
        "calibration", help="check a camera calibration (any form) and print its figures; draw it over a frame")
    calibration.add_argument("file", help="calibration file: OCamCalib JSON, ROS CameraInfo YAML, Kalibr camchain ...")
    calibration.add_argument("--image", metavar="FRAME", help="a frame of the camera to draw the calibration over")
    calibration.add_argument("--out", metavar="PNG", help="with --image: the picture to write")
    calibration.add_argument("--json", action="store_true", help="print the summary as JSON")
    calibration.set_defaults(run=_calibration)

    calibrate = commands.add_parser(
        "calibrate", help="fit a fisheye lens (Kannala-Brandt) to views of a chessboard; write its calibration")
    calibrate.add_argument("inputs", nargs="+", metavar="IMAGES_OR_FOLDERS",
                           help="image files and folders of images (png, jpg, jpeg, bmp); with --topic, bags")
    calibrate.add_argument("--board", required=True, metavar="COLSxROWS", help="inner corners of the board, e.g. 9x6")
    calibrate.add_argument("--square", required=True, metavar="METRES", help="side of one square in metres")
    calibrate.add_argument("--out", required=True, metavar="FILE",
                           help="Kalibr camchain YAML to write (.yaml or .yml); <stem>.camera_info.yaml goes beside it")
    calibrate.add_argument("--topic", metavar="T",
                           help="read the images of topic T (Image or CompressedImage) from the inputs, as bags")
    calibrate.set_defaults(run=_calibrate)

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
