"""`egomocap estimator-report`: an estimator's figures and pictures on held-out renders
(:mod:`egomocap.eval.estimator_report`)."""

import argparse
from pathlib import Path

from ego_pose_estimator.estimator import DECODING, FLIP_TEST
from ego_pose_estimator.network import DECODINGS
from egomocap.cli.options import add_calibration_option, add_environments_option, add_model_option, environments_option
from egomocap.data.paths import EGOWHOLEMOCAP_CALIBRATION, default_calibration
from egomocap.eval.estimator_report import estimator_report
from egomocap.render.sequences import DEFAULT_RENDERER, RENDERERS


def add_estimator_report_command(commands):
    parser = commands.add_parser("estimator-report",
                                 help="an estimator's validation figures and pictures on renders of the val split")
    parser.add_argument("--data", required=True, help="folder written by `egomocap dataset`")
    add_model_option(parser)
    add_calibration_option(parser, "the cameras to render the val frames for, one report each", default="rigs", many=True)
    parser.add_argument("--out", required=True, help="folder for ESTIMATOR.json, ESTIMATOR.md, ESTIMATOR_val.png")
    parser.add_argument("--cache", default="data/estimator_cache", help="folder for the cached renders")
    parser.add_argument("--jobs", type=int, default=2, help="render processes")
    parser.add_argument("--renderer", choices=RENDERERS, default=DEFAULT_RENDERER,
                        help="val renders: anny meshes (the shipped model's training data) or capsule bodies")
    parser.add_argument("--flip-test", action=argparse.BooleanOptionalAction, default=FLIP_TEST,
                        help="also run each frame mirrored and average (the estimator node's flip_test; default off)")
    parser.add_argument("--decoding", choices=DECODINGS, default=DECODING,
                        help="each joint's ray: its heatmap's peak (default) or mean (the estimator node's decoding)")
    parser.add_argument("--train-cache", help="the --cache of a train-estimator run: also the figures on a sample "
                                              "of its train renders (seen against unseen poses)")
    parser.add_argument("--train-frames", type=int, default=1440, help="train renders sampled (default 1440)")
    add_environments_option(parser)
    parser.set_defaults(run=_run_estimator_report)


def _run_estimator_report(args):
    calibrations = args.calibration or [default_calibration(), EGOWHOLEMOCAP_CALIBRATION]
    for calibration in calibrations:
        if not Path(calibration).is_file():
            raise ValueError(f"calibration {calibration}: no such file")
    if args.train_frames < 1:
        raise ValueError("--train-frames must be at least 1")
    estimator_report(args.model, args.data, calibrations, args.out, args.cache, jobs=args.jobs, renderer=args.renderer,
                     flip_test=args.flip_test, train_cache=args.train_cache, train_frames=args.train_frames,
                     decoding=args.decoding, environments=environments_option(args.environments, args.renderer))
    print((Path(args.out) / "ESTIMATOR.md").read_text(), end="")
