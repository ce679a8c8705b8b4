"""`egomocap`: the system's command-line tools, one module of this package per command.

Each module adds its parser (``add_..._command``) and runs the command by calling the library
(``egomocap.runs``, ``bags``, ``eval``, ...); no library module imports this package. Each command
exits non-zero with a one-line message naming the problem on bad input, never a bare traceback.
"""

import argparse
import faulthandler
import signal
import sys

from egomocap.cli.bag import add_bag_commands
from egomocap.cli.bench import add_bench_command
from egomocap.cli.calibrate import add_calibrate_command
from egomocap.cli.calibration import add_calibration_command
from egomocap.cli.data import add_data_commands
from egomocap.cli.dataset import add_dataset_command
from egomocap.cli.demo import add_demo_command
from egomocap.cli.estimator_report import add_estimator_report_command
from egomocap.cli.eval import add_eval_commands
from egomocap.cli.export import add_export_command
from egomocap.cli.export_estimator import add_export_estimator_command
from egomocap.cli.launch import add_launch_command
from egomocap.cli.prior import add_prior_command
from egomocap.cli.render import add_render_command
from egomocap.cli.soak import add_soak_command
from egomocap.cli.train_estimator import add_train_estimator_command
from egomocap.cli.train_prior import add_train_prior_command


def build_parser():
    parser = argparse.ArgumentParser(prog="egomocap", description=__doc__.splitlines()[0])
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    add_calibration_command(commands)
    add_calibrate_command(commands)
    add_export_estimator_command(commands)
    add_data_commands(commands)
    add_dataset_command(commands)
    add_render_command(commands)
    add_train_prior_command(commands)
    add_train_estimator_command(commands)
    add_estimator_report_command(commands)
    add_prior_command(commands)
    add_eval_commands(commands)
    add_bench_command(commands)
    add_bag_commands(commands)
    add_export_command(commands)
    add_launch_command(commands)
    add_demo_command(commands)
    add_soak_command(commands)
    return parser


def main(argv=None):
    from ego_msgs_py.lifetime import answer_ctrl_c, die_with_parent

    die_with_parent()  # started by the demo, the bench or a test: end with it
    answer_ctrl_c()
    # `kill -USR1 PID` prints where each thread of a stuck run is (stderr, the process's own).
    faulthandler.register(signal.SIGUSR1, file=sys.__stderr__, all_threads=True)
    args = build_parser().parse_args(argv)
    try:
        return args.run(args) or 0
    except (ValueError, OSError) as err:
        print(f"egomocap {args.command}: error: {err}", file=sys.stderr)
        return 2

