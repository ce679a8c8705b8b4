"""`egomocap train-estimator`: the fisheye pose network trained on renders (:mod:`egomocap.train.estimator`).

The training options come from ``--recipe FILE`` (YAML, :class:`~egomocap.train.options.TrainingOptions`'
fields) where given, and from the options on the command line, which win over the recipe's."""

import dataclasses
import json
import re
from pathlib import Path

from egomocap.cli.options import add_calibration_option, add_environments_option, environments_option
from egomocap.data.paths import default_calibration
from egomocap.render.sequences import RENDERERS
from egomocap.train.estimator import train_estimator
from egomocap.train.options import PRECISIONS, TrainingOptions
from egomocap.train.renders import IMAGE_FORMATS

DEFAULTS = TrainingOptions()


def _default(name):
    return f"default {getattr(DEFAULTS, name)}"


def add_train_estimator_command(commands):
    parser = commands.add_parser("train-estimator", help="train the fisheye pose network on renders of a dataset")
    parser.add_argument("--data", required=True, help="folder written by `egomocap dataset`")
    add_calibration_option(parser, "the camera the training frames are rendered for")
    parser.add_argument("--out", required=True, help="folder for estimator.pt and estimator.json")
    parser.add_argument("--cache", default="data/estimator_cache",
                        help="folder for the cached renders and the checkpoint (default: data/estimator_cache)")
    parser.add_argument("--recipe", metavar="YAML",
                        help="training options from a file (YAML, e.g. training/estimator_v3.yaml); "
                             "the options below override it")
    parser.add_argument("--steps", type=int, help=_default("steps"))
    parser.add_argument("--batch", type=int, help=_default("batch"))
    parser.add_argument("--lr", type=float, help=_default("lr"))
    parser.add_argument("--looks", type=int, help="renders of each training frame, each with other bodies and "
                                                  f"scenes ({_default('looks')})")
    parser.add_argument("--distance-weight", type=float, help=_default("distance_weight"))
    parser.add_argument("--joint-weight", type=float,
                        help="weight of the 3D error (m) of the joints placed by the mean decoding (default 0: off)")
    parser.add_argument("--val-every", type=int, help=_default("val_every"))
    parser.add_argument("--seed", type=int, help=_default("seed"))
    parser.add_argument("--threads", type=int, help=_default("threads"))
    parser.add_argument("--jobs", type=int, help=f"render processes ({_default('jobs')})")
    parser.add_argument("--config", help='network config as JSON, e.g. \'{"widths": [32, 64, 128, 256]}\'')
    parser.add_argument("--resume", action="store_true", help="continue from the checkpoint (--checkpoint)")
    parser.add_argument("--renderer", choices=RENDERERS,
                        help=f"training renders: anny meshes or capsule bodies ({_default('renderer')})")
    parser.add_argument("--precision", choices=PRECISIONS,
                        help="bfloat16 autocast or float32 (default auto: bfloat16 where the CPU has it natively)")
    parser.add_argument("--partial-crops", type=float,
                        help="share of the training images cut by a straight edge through the circle "
                             f"({_default('partial_crops')})")
    parser.add_argument("--checkpoint", help="the resumable state's file (default: in --cache)")
    add_environments_option(parser)
    parser.add_argument("--max-zoom", type=float,
                        help="zoom the images by up to this share in augmentation, a lens of another focal length "
                             f"({_default('max_zoom')})")
    parser.add_argument("--occluders", type=float,
                        help="share of the training images with a piece of another laid over part of it (default 0)")
    parser.add_argument("--max-shift", type=float, dest="max_shift_px",
                        help="move the principal point by up to this many fisheye pixels in augmentation, for "
                             "rigs like the training camera used without their calibration (default 0)")
    parser.add_argument("--pose-mix", type=float,
                        help="share of the training chunks whose poses are composed from limbs of other clips "
                             "with the head turned (mesh renderer; default 0)")
    parser.add_argument("--init-from", help="an estimator.pt of an earlier run to fine-tune (its network config, "
                                            "or --config with more blocks per stage: the added blocks start as "
                                            "the identity)")
    parser.add_argument("--train-images", choices=IMAGE_FORMATS,
                        help="how the train renders are cached: JPEG at quality 95 (default; a tenth of the disk, "
                             "so more looks fit) or raw pixels (npy; an npy cache is kept and encoded)")
    parser.set_defaults(run=_run_train_estimator)


FLAGS = {"max_shift_px": "--max-shift"}  # the fields whose option is not their name with dashes


def _as_flags(error):
    """A TrainingOptions error with each field named as the command line's option."""
    text = str(error)
    for field in dataclasses.fields(TrainingOptions):
        flag = FLAGS.get(field.name, "--" + field.name.replace("_", "-"))
        text = re.sub(rf"\b{field.name}\b", flag, text)
    return text


def training_options(args):
    """:class:`TrainingOptions` of the recipe (if any) with the command line's options on top."""
    given = {field.name: getattr(args, field.name) for field in dataclasses.fields(TrainingOptions)
             if getattr(args, field.name, None) is not None}
    if args.config:
        try:
            given["config"] = json.loads(args.config)
        except json.JSONDecodeError as err:
            raise ValueError(f"--config is not valid JSON ({err.msg})") from None
        if not isinstance(given["config"], dict):
            raise ValueError("--config must be a JSON object")
    if args.recipe:
        options = TrainingOptions.from_recipe(args.recipe, **given)
    else:
        try:
            options = TrainingOptions(**given)
        except ValueError as err:
            raise ValueError(_as_flags(err)) from None
    # --environments none, or the default (the shared panoramas for the mesh renderer), unless the recipe names a set
    if args.environments is not None or not (args.recipe and options.environments):
        folder = environments_option(args.environments, options.renderer)
        options = dataclasses.replace(options, environments=str(folder) if folder else None)
    return options


def _run_train_estimator(args):
    options = training_options(args)
    metadata = train_estimator(args.data, args.calibration or default_calibration(), args.out, args.cache, options,
                               resume=args.resume, checkpoint=args.checkpoint)
    v = metadata["validation"]
    print(json.dumps({"out": str(Path(args.out) / "estimator.pt"), "file_bytes": metadata["file_bytes"],
                      "seconds": metadata["training"]["seconds"], "error_2d_px": round(v["error_2d_px"], 2),
                      "pck_5_percent": round(v["pck_5_percent"], 4), "mpjpe_mm": round(v["mpjpe_mm"], 1),
                      "pa_mpjpe_mm": round(v["pa_mpjpe_mm"], 1)}))
