"""`egomocap train-prior`: a motion prior trained on the dataset's windows (:mod:`egomocap.train.prior`)."""

import json

from ego_global_optimizer.priors import (
    ARCHITECTURES,
    PAPER_CONV,
)
from egomocap.train.prior import GLOBAL_FRAMES, train_prior


def add_train_prior_command(commands):
    parser = commands.add_parser("train-prior", help="train a motion prior (VAE or GMM) on a dataset folder")
    parser.add_argument("--data", required=True, help="folder written by `egomocap dataset`")
    parser.add_argument("--kind", choices=("local", "global"), required=True)
    parser.add_argument("--arch", choices=ARCHITECTURES, default="conv")
    parser.add_argument("--global-frame", choices=tuple(GLOBAL_FRAMES), default="gravity",
                        help="frame of a global prior's windows: gravity-aligned at the first neck "
                             "(default) or the first camera's (the release's)")
    parser.add_argument("--paper-size", action="store_true", help="the paper's conv VAE (latent 2048, 32.6 M parameters)")
    parser.add_argument("--config", help='architecture as JSON instead of the default of --arch, e.g. '
                                         '\'{"arch": "conv", "channels": [64, 64, 128, 128, 128], "latent": 128}\'')
    parser.add_argument("--out", required=True, help="output .pt file (a .json and a .ckpt go beside it)")
    parser.add_argument("--epochs", type=int, default=20)
    parser.add_argument("--batch", type=int, default=64)
    parser.add_argument("--lr", type=float, default=1e-3)
    parser.add_argument("--beta", type=float, default=0.01, help="weight of the KL term")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--resume", action="store_true", help="continue from the checkpoint beside --out")
    parser.set_defaults(run=_run_train_prior)


def _run_train_prior(args):
    if args.paper_size and args.arch != "conv":
        raise ValueError("--paper-size is the paper's conv VAE: use it with --arch conv")
    config = PAPER_CONV if args.paper_size else None
    if args.config:
        try:
            config = json.loads(args.config)
        except json.JSONDecodeError as err:
            raise ValueError(f"--config is not valid JSON ({err.msg})") from None
        if not isinstance(config, dict) or config.get("arch") != args.arch:
            raise ValueError(f"--config must be a JSON object with \"arch\": \"{args.arch}\" (as --arch)")
    kind = "local" if args.kind == "local" else GLOBAL_FRAMES[args.global_frame]
    metadata = train_prior(args.data, kind, args.arch, args.out, epochs=args.epochs, batch=args.batch, lr=args.lr,
                           beta=args.beta, seed=args.seed, resume=args.resume, threads=args.threads,
                           config=config)
    print(json.dumps({"out": args.out, "parameters": metadata["parameters"], "file_bytes": metadata["file_bytes"],
                      "seconds": metadata["training"]["seconds_this_run"], **metadata["validation"]}))
