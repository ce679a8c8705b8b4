"""`egomocap render`: fisheye images and labels of egocentric sequences, and contact sheets
(:mod:`egomocap.render.sequences`)."""

import argparse
import time
from pathlib import Path

from egomocap.cli.options import add_calibration_option, add_environments_option, environments_option
from egomocap.render.environment import environment_set
from egomocap.render.renderer import FisheyeRenderer, contact_sheet, heatmap_sheet
from egomocap.render.sequences import load_sequence, render_sequence, sequence_files


def _positive_int(text):
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive whole number, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive whole number, got {text!r}")
    return value


def add_render_command(subparsers):
    """Add the ``render`` subcommand to an argparse subparsers object (its ``run`` is set)."""
    parser = subparsers.add_parser(
        "render", help="fisheye images + ground-truth heatmaps from egocentric sequences")
    parser.add_argument("--sequences", nargs="+", required=True, metavar="DIR_OR_NPZ",
                        help="sequence npz files, or folders of them")
    add_calibration_option(parser, "the camera to render for", required=True)
    parser.add_argument("--out", required=True, metavar="DIR", help="output folder: one sub-folder per sequence")
    parser.add_argument("--size", choices=("256", "full"), default="256",
                        help="256: the Mo2Cap2 network crop (default); full: the 1280x1024 image")
    parser.add_argument("--every", type=_positive_int, default=1, metavar="N", help="render every N-th frame (default 1)")
    parser.add_argument("--seed", type=int, default=0, metavar="S", help="randomisation seed (default 0)")
    parser.add_argument("--max-frames", type=_positive_int, default=None, metavar="N",
                        help="at most N rendered frames per sequence")
    parser.add_argument("--contact-sheet", metavar="PNG",
                        help="also write a picture of a few frames per sequence with their 2D joints")
    parser.add_argument("--heatmap-sheet", metavar="PNG", help="also write the first frame's heatmaps overlaid")
    parser.add_argument("--renderer", choices=("capsules", "mesh"), default="capsules",
                        help="capsule bodies on the mocap's skeleton (default), or an anny mesh posed from it (the "
                             "estimator's training renders), whose joints are then the labels")
    add_environments_option(parser)
    parser.set_defaults(run=run_render)
    return parser


def run_render(args):
    files = sequence_files(args.sequences)
    environments = environments_option(args.environments, args.renderer)
    if environments and args.renderer != "mesh":
        raise ValueError("--environments are drawn by the mesh renderer: pass --renderer mesh")
    if args.renderer == "mesh":
        # numba, of the render extra: loaded only when meshes are drawn
        from egomocap.render.mesh_renderer import MeshRenderer

        renderer = MeshRenderer.from_file(args.calibration)
    else:
        renderer = FisheyeRenderer.from_file(args.calibration)
    environments = environment_set(str(environments)) if environments else None
    sequences = [(file, load_sequence(file)) for file in files]  # check every input before rendering
    size = "full" if args.size == "full" else int(args.size)
    out = Path(args.out)
    pictures, captions = [], []
    for file, sequence in sequences:
        start = time.perf_counter()
        count, frames = render_sequence(renderer, sequence, out / file.stem, file.stem, size, args.every,
                                        args.max_frames, args.seed, keep=3 if args.contact_sheet else 1,
                                        environments=environments)
        elapsed = time.perf_counter() - start
        print(f"{file.stem}: {count} frames -> {out / file.stem} ({count / elapsed:.1f} frames/s)")
        pictures += frames
        captions += [file.stem] * len(frames)
    if args.contact_sheet:
        contact_sheet(pictures, args.contact_sheet, columns=3, tile_height=300, labels=captions)
    if args.heatmap_sheet:
        heatmap_sheet(pictures[0], args.heatmap_sheet)
