"""`egomocap calibrate`: a fisheye calibration from views of a chessboard (docs/cameras.md)."""
from egomocap.camera.calibrate import Board, calibrate


def add_calibrate_command(commands):
    parser = commands.add_parser(
        "calibrate", help="fit a fisheye lens (Kannala-Brandt) to views of a chessboard; write its calibration")
    parser.add_argument("inputs", nargs="+", metavar="IMAGES_OR_FOLDERS",
                        help="image files and folders of images (png, jpg, jpeg, bmp); with --topic, bags")
    parser.add_argument("--board", required=True, metavar="COLSxROWS", help="inner corners of the board, e.g. 9x6")
    parser.add_argument("--square", required=True, metavar="METRES", help="side of one square in metres")
    parser.add_argument("--out", required=True, metavar="FILE",
                        help="Kalibr camchain YAML to write (.yaml or .yml); <stem>.camera_info.yaml goes beside it")
    parser.add_argument("--topic", metavar="T",
                        help="read the images of topic T (Image or CompressedImage) from the inputs, as bags")
    parser.set_defaults(run=_run_calibrate)


def _run_calibrate(args):
    report = calibrate(args.inputs, Board.parse(args.board, args.square), args.out, topic=args.topic)
    print("\n".join(report.lines()))
