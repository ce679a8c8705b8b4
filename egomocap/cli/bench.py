"""`egomocap bench --out BENCH.json`: the performance figures (:mod:`egomocap.runs.bench`)."""

import json
from pathlib import Path

from egomocap.cli.options import add_calibration_option
from egomocap.data.paths import default_calibration
from egomocap.runs.bench import run_bench


def add_bench_command(commands):
    parser = commands.add_parser("bench", help="performance benchmarks (medians) -> BENCH.json")
    parser.add_argument("--out", required=True, help="output JSON file")
    add_calibration_option(parser)
    parser.add_argument("--repeats", type=int, default=9)
    parser.add_argument("--latency-runs", type=int, default=3, help="live runs of the node graph for the latency")
    parser.add_argument("--load", type=int, default=0, metavar="N",
                        help="also measure the latency beside N busy loops that the bench starts and ends "
                             "(latency_under_load; default 0: idle only)")
    parser.add_argument("--compare-model", metavar="PT", help="another network of train-estimator (e.g. the one the "
                        "shipped network replaced) timed in the same runs, torch and ONNX Runtime")
    parser.set_defaults(run=_run_bench)


def _run_bench(args):
    if args.latency_runs < 1:
        raise ValueError(f"--latency-runs must be at least 1 (got {args.latency_runs})")
    if args.load < 0:
        raise ValueError(f"--load must not be negative (got {args.load})")
    if args.compare_model:
        from ego_pose_estimator.network import load_model

        load_model(args.compare_model)  # a bad file stops here, before minutes of benchmarks
    figures = run_bench(args.calibration or default_calibration(), args.repeats, args.latency_runs, args.compare_model,
                        args.load)
    Path(args.out).write_text(json.dumps(figures, indent=2))
    print(json.dumps(figures, indent=2))
