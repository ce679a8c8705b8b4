"""`egomocap launch`: the node graph in the foreground, each node's output prefixed with its name;
Ctrl-C stops both (:class:`egomocap.runs.graph.NodeGraph`)."""

import os
import signal
import sys
import threading

from egomocap.cli.options import add_calibration_option
from egomocap.data.paths import FASTDDS_PROFILE
from egomocap.runs.graph import NodeGraph, input_parameters, parse_overrides


def add_launch_command(commands):
    parser = commands.add_parser("launch", help="start the node graph (both nodes) from the pip install")
    add_calibration_option(parser, default="camera_info")
    parser.add_argument("--input-type", choices=("raw", "compressed"), default="raw",
                        help="sensor_msgs/Image on /ego/fisheye/image_raw (default) or CompressedImage on "
                             "/ego/fisheye/image_raw/compressed")
    parser.add_argument("--estimator-params-file", action="append", default=[],
                        help="more parameters for the estimator node (after its packaged file)")
    parser.add_argument("--optimizer-params-file", action="append", default=[],
                        help="more parameters for the optimiser node (after its packaged file)")
    parser.add_argument("--estimator-param", action="append", metavar="NAME:=VALUE", help="one estimator parameter")
    parser.add_argument("--optimizer-param", action="append", metavar="NAME:=VALUE", help="one optimiser parameter")
    parser.add_argument("--log-dir", default="launch_logs", help="where each node's log is written")
    parser.set_defaults(run=_run_launch)


def _run_launch(args):
    env = dict(os.environ)
    # Loopback discovery and the shared-memory profile unless the user chose otherwise.
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    env.setdefault("FASTRTPS_DEFAULT_PROFILES_FILE", str(FASTDDS_PROFILE))
    estimator = {**input_parameters(args.input_type), **parse_overrides(args.estimator_param, "--estimator-param")}
    optimizer = parse_overrides(args.optimizer_param, "--optimizer-param")
    graph = NodeGraph(args.calibration, args.log_dir,
                      parameters={"ego_pose_estimator": estimator, "ego_global_optimizer": optimizer},
                      params_files={"ego_pose_estimator": args.estimator_params_file,
                                    "ego_global_optimizer": args.optimizer_params_file},
                      env=env, echo=lambda line: print(line, end="", flush=True))
    stopping = threading.Event()
    for signum in (signal.SIGTERM, signal.SIGHUP):  # a kill, a closed terminal: as Ctrl-C
        signal.signal(signum, lambda *_: stopping.set())
    failure = None
    try:
        graph.start()
        print(f"egomocap launch: both nodes running (domain {env.get('ROS_DOMAIN_ID', '0')}, discovery "
              f"{env['ROS_AUTOMATIC_DISCOVERY_RANGE']}); Ctrl-C stops them", flush=True)
        while not stopping.is_set() and not graph.exited():
            stopping.wait(0.2)
        died = graph.exited()
        if died:
            failure = f"{', '.join(f'{p} exited with status {s}' for p, s in died)}; logs in {args.log_dir}"
    except KeyboardInterrupt:
        pass
    except RuntimeError as err:  # a node that would not start: its log says why
        failure = str(err)
    finally:
        statuses = graph.stop()
    if failure:
        print(f"egomocap launch: error: {failure}", file=sys.stderr)
        return 1
    print(f"egomocap launch: stopped ({', '.join(f'{p} {s}' for p, s in statuses.items())})")
    return 0
