"""`egomocap prior reconstruct | interpolate | table`: look inside trained motion priors
(:mod:`egomocap.train.prior_tools`)."""

import json
from pathlib import Path

from ego_global_optimizer.priors import WINDOW, load_prior, parameter_count
from ego_msgs_py.skeleton import JOINT_NAMES
from egomocap.train.prior import clip_windows
from egomocap.train.prior_tools import figures_table, interpolation_picture, latent_of, reconstruction_errors_mm


def add_prior_command(commands):
    parser = commands.add_parser("prior", help="reconstruct clips with a motion prior, or interpolate its latents")
    tools = parser.add_subparsers(dest="tool", required=True, metavar="TOOL")
    rec = tools.add_parser("reconstruct", help="per-joint reconstruction error of a dataset clip")
    rec.add_argument("--prior", required=True)
    rec.add_argument("--sequence", required=True, help="a clip .npz of `egomocap dataset`")
    rec.set_defaults(run=_run_reconstruct)
    mix = tools.add_parser("interpolate", help="picture of decoded latent interpolations between two windows")
    mix.add_argument("--prior", required=True)
    mix.add_argument("--from", dest="start", required=True, metavar="CLIP.npz:FRAME|random:SEED",
                     help="the window starting at FRAME of a dataset clip, or a sample of the prior")
    mix.add_argument("--to", dest="end", required=True, metavar="CLIP.npz:FRAME|random:SEED")
    mix.add_argument("--steps", type=int, default=5)
    mix.add_argument("--out", required=True, help="PNG file")
    mix.set_defaults(run=_run_interpolate)
    table = tools.add_parser("table", help="Markdown table of trained priors' validation figures")
    table.add_argument("records", nargs="+", help=".json records written beside trained priors")
    table.set_defaults(run=_run_table)


def _run_reconstruct(args):
    prior = load_prior(args.prior)
    windows = clip_windows(Path(args.sequence), prior.kind)
    if not len(windows):
        raise ValueError(f"{args.sequence}: shorter than one {WINDOW}-frame window")
    errors = reconstruction_errors_mm(prior, windows)
    print(f"{Path(args.sequence).name}: {len(windows)} windows, {prior.kind} {prior.config['arch']} prior")
    print("| joint | mean error (mm) |\n|---|---|")
    for j, name in enumerate(JOINT_NAMES):
        print(f"| {name} | {errors[..., j].mean():.1f} |")
    print(f"| all (MPJPE) | {errors.mean():.1f} |")


def _run_table(args):
    records = []
    for path in map(Path, args.records):
        try:
            record = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError) as err:
            raise ValueError(f"prior record {path}: cannot read ({err})") from None
        weights = path.with_suffix(".pt")
        if weights.exists():  # count from the weights, so every row counts the same way
            record["parameters"] = parameter_count(load_prior(weights))
        records.append(record)
    print(figures_table(records))


def _run_interpolate(args):
    prior = load_prior(args.prior)
    if not prior.is_vae:
        raise ValueError(f"a {prior.config['arch']} prior has no latent space to interpolate")
    interpolation_picture(prior, latent_of(prior, args.start), latent_of(prior, args.end), args.out, steps=args.steps)
    print(f"wrote {args.out}")
