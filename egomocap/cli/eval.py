"""`egomocap eval` and `egomocap tune`: the offline benchmark (:mod:`egomocap.eval.benchmark`)."""

import argparse
import json
import os
import time
from dataclasses import asdict, replace
from pathlib import Path

from ego_pose_estimator.estimator import DECODING, FLIP_TEST
from ego_pose_estimator.network import DECODINGS
from egomocap.cli.options import add_calibration_option, add_environments_option, environments_option
from egomocap.data.paths import default_calibration
from egomocap.eval.benchmark import ClipEvaluator, build_report, write_outputs
from egomocap.eval.inputs import cached_estimator, select_clips
from egomocap.eval.methods import METHODS, default_settings, settings_from_dict
from egomocap.eval.tune import tune
from egomocap.render.environment import environment_set
from egomocap.render.sequences import DEFAULT_RENDERER, RENDERERS
from egomocap.synth.dataset import SPLITS


def add_eval_commands(commands):
    for name in ("eval", "tune"):
        helps = {"eval": "the offline benchmark: baselines, ours and ablations -> REPORT.json (+ .md, plots)",
                 "tune": "choose the optimiser's weights on the val split -> settings JSON"}
        parser = commands.add_parser(name, help=helps[name])
        parser.add_argument("--mocap", nargs="+", required=True, help="mocap files or folders (BVH, ASF/AMC, AMP npy)")
        parser.add_argument("--out", required=True, help="output JSON file")
        parser.add_argument("--split", choices=SPLITS + ("all",), default="all" if name == "eval" else "val",
                            help="only the clips of this split's performers (egomocap dataset's split)")
        add_calibration_option(parser, "the camera the frames are rendered for")
        parser.add_argument("--estimator", default="shipped",
                            help="shipped (default): the shipped network on rendered frames; oracle: ground-truth "
                                 "heatmaps with the documented noise of egomocap.eval.oracle; or a model file: a .pt of "
                                 "`egomocap train-estimator` or the YAML of a TorchScript / ONNX model")
        parser.add_argument("--seed", type=int, default=0)
        parser.add_argument("--jobs", type=int, default=min(2, os.cpu_count() or 1), help="worker processes")
        parser.add_argument("--max-frames", type=int, default=None, help="at most N frames per clip (quick runs)")
        parser.add_argument("--renderer", choices=RENDERERS, default=DEFAULT_RENDERER,
                            help="how the frames are drawn: an anny mesh posed from the mocap (whose joints are "
                                 "then the truth; the default), or capsule bodies on the mocap's skeleton")
        parser.add_argument("--flip-test", action=argparse.BooleanOptionalAction, default=FLIP_TEST,
                            help="run a network estimator also on each frame mirrored and average (the estimator "
                                 "node's flip_test; default off)")
        parser.add_argument("--decoding", choices=DECODINGS, default=DECODING,
                            help="each joint's ray: its heatmap's peak (default) or mean (the estimator node's "
                                 "decoding)")
        add_environments_option(parser)
        if name == "eval":
            parser.add_argument("--methods", nargs="+", choices=METHODS, default=list(METHODS))
            parser.add_argument("--save-predictions", metavar="DIR", help="one <clip>.npz per clip: gt_global + each method")
            parser.add_argument("--settings", help="settings JSON from `egomocap tune` (default: the shipped ones)")
            parser.add_argument("--slam-scale", type=float, default=1.0,
                                help="monocular scale of the simulated SLAM (odometry units per metre)")
            parser.add_argument("--scale-mode", choices=("metric", "body"), default="metric",
                                help="take the odometry as metres, or estimate its scale from the body")
            parser.set_defaults(run=_run_eval)
        else:
            parser.add_argument("--sweeps", type=int, default=2)
            parser.add_argument("--start", help="settings JSON of an earlier `egomocap tune` to start from "
                                                "(default: the shipped settings)")
            parser.set_defaults(run=_run_tune)


def _common(args):
    calibration = args.calibration or default_calibration()
    if not Path(calibration).is_file():
        raise ValueError(f"calibration {calibration}: no such file")
    if args.jobs < 1:
        raise ValueError(f"--jobs must be at least 1 (got {args.jobs})")
    if args.estimator == "oracle" and args.flip_test:
        raise ValueError("--flip-test runs a network twice; the oracle estimator has none")
    if args.estimator == "oracle" and args.decoding != DECODING:
        raise ValueError("--decoding decodes a network's heatmaps; the oracle estimator has none")
    if args.estimator != "oracle":
        cached_estimator(args.estimator, calibration)  # a bad model file stops here, before any worker starts
    args.environments = environments_option(args.environments, args.renderer)
    if args.environments and args.renderer != "mesh":
        raise ValueError("--environments are drawn by the mesh renderer; pass --environments none with "
                         "--renderer capsules")
    if args.environments:
        environment_set(str(args.environments))  # a bad folder stops here, before any worker starts
    return calibration, select_clips(args.mocap, args.split), args.split


def load_settings(path):
    """The settings of an `egomocap tune` output file, or the shipped ones for None."""
    if path is None:
        return default_settings()
    try:
        return settings_from_dict(json.loads(Path(path).read_text())["settings"])
    except (OSError, KeyError, TypeError, json.JSONDecodeError) as err:
        raise ValueError(f"settings {path}: not a settings file of `egomocap tune` ({err})") from None


def _run_eval(args):
    calibration, files, split = _common(args)
    settings = load_settings(args.settings)
    if not args.slam_scale > 0:
        raise ValueError(f"--slam-scale must be positive (got {args.slam_scale})")
    settings = replace(settings, optimizer=replace(settings.optimizer, scale_mode=args.scale_mode))
    methods = list(dict.fromkeys(args.methods))
    with ClipEvaluator(files, calibration, split, args.estimator, args.seed, args.jobs, args.max_frames,
                       args.slam_scale, args.renderer, args.flip_test, args.decoding, args.environments) as evaluator:
        results = evaluator.run(methods, [settings], keep_predictions=True)[0]
    report = build_report(results, methods, calibration, args.estimator, settings, args.seed, args.slam_scale,
                          args.renderer, args.flip_test, args.decoding, args.environments)
    markdown = write_outputs(report, results, args.out, args.save_predictions)
    print(markdown.read_text(), end="")


def _run_tune(args):
    calibration, files, split = _common(args)
    start = time.perf_counter()
    with ClipEvaluator(files, calibration, split, args.estimator, args.seed, args.jobs, args.max_frames,
                       renderer=args.renderer, flip_test=args.flip_test, decoding=args.decoding,
                       environments=args.environments) as evaluator:
        settings, record = tune(evaluator, start=load_settings(args.start), sweeps=args.sweeps)
        clips = sorted({r["name"] for r in evaluator.run(["slam"], [settings])[0]})
    out = {"settings": asdict(settings), "tuned_on": {"split": split, "clips": clips},
           "estimator": args.estimator, "flip_test": args.flip_test, "decoding": args.decoding,
           "renderer": args.renderer, "seed": args.seed, "seconds": round(time.perf_counter() - start, 1),
           "environments": str(args.environments) if args.environments else None,
           "candidates": record}
    Path(args.out).write_text(json.dumps(out, indent=2))
    print(json.dumps(out["settings"], indent=2))
