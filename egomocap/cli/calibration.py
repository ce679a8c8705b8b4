"""`egomocap calibration FILE`: check a calibration of any form, print its figures, draw it over a frame."""

import json

from egomocap.camera.calibration_check import calibration_figures, write_calibration_check


def add_calibration_command(commands):
    parser = commands.add_parser(
        "calibration", help="check a camera calibration (any form) and print its figures; draw it over a frame")
    parser.add_argument("file", help="calibration file: OCamCalib JSON, ROS CameraInfo YAML, Kalibr camchain ...")
    parser.add_argument("--image", metavar="FRAME", help="a frame of the camera to draw the calibration over")
    parser.add_argument("--out", metavar="PNG", help="with --image: the picture to write")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")
    parser.set_defaults(run=_run_calibration)


def _run_calibration(args):
    from ego_msgs_py.calibration_files import load_camera

    if (args.image is None) != (args.out is None):
        raise ValueError("--image FRAME and --out PNG go together")
    camera = load_camera(args.file)
    figures = calibration_figures(camera, args.file)
    if args.image is not None:
        figures["check_image"] = str(write_calibration_check(camera, args.image, args.out, title=str(args.file)))
    if args.json:
        print(json.dumps(figures, indent=2))
        return
    for key, value in figures.items():
        print(f"{key:30s} {value}")
