"""`egomocap export-estimator`: our estimator as ONNX or TorchScript, with the YAML that describes it."""

from egomocap.cli.options import add_model_option


def add_export_estimator_command(commands):
    parser = commands.add_parser("export-estimator",
                                 help="write our estimator as TorchScript or ONNX + its YAML (for other runtimes)")
    add_model_option(parser, "the network to export", exported=False)
    parser.add_argument("--format", choices=("onnx", "torchscript"), required=True)
    parser.add_argument("--out", required=True, help="output folder")
    parser.set_defaults(run=_run_export_estimator)


def _run_export_estimator(args):
    from ego_pose_estimator.estimator import SHIPPED_MODEL, export_model
    from ego_pose_estimator.network import load_model

    path = export_model(load_model(SHIPPED_MODEL if args.model == "shipped" else args.model), args.out, args.format)
    print(path)
