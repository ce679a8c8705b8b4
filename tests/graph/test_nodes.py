"""The two node executables, as colcon installs them (what `ros2 run` starts) and as pip does."""

import subprocess
import sys
import time
from pathlib import Path

import pytest
import rclpy
import yaml

from ego_global_optimizer.node import DEFAULT_PARAMETERS as OPTIMIZER_DEFAULTS
from ego_pose_estimator.node import DEFAULT_PARAMETERS as ESTIMATOR_DEFAULTS

from data_files import CALIBRATIONS, REPO

INSTALL = REPO / "ros_ws" / "install"
VENV_BIN = Path(sys.executable).parent
NODES = {
    "ego_pose_estimator": ("ego-pose-estimator", "pose_estimator.yaml", ESTIMATOR_DEFAULTS),
    "ego_global_optimizer": ("ego-global-optimizer", "global_optimizer.yaml", OPTIMIZER_DEFAULTS),
}


def colcon_node(package):
    executable = INSTALL / package / "lib" / package / "node"
    if not executable.exists():
        pytest.fail(f"{executable} is missing: run `make install` (colcon build of ros_ws)")
    return executable


def ros2_run(processes, package, *ros_args):
    """What `ros2 run <package> node` does on a full install: the sourced workspace, then exec."""
    command = f"source {INSTALL / 'setup.bash'} && exec {colcon_node(package)} --ros-args {' '.join(ros_args)}"
    return processes.start(["bash", "-c", command], name=package)




def node_names_on_the_graph(timeout=10, expected=()):
    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        probe = rclpy.create_node("graph_probe", context=context)
        deadline = time.monotonic() + timeout
        names = []
        while time.monotonic() < deadline:
            names = probe.get_node_names()
            if all(n in names for n in expected):
                break
            time.sleep(0.1)
        probe.destroy_node()
        return names
    finally:
        rclpy.shutdown(context=context)


@pytest.mark.parametrize("package", sorted(NODES))
def test_colcon_installed_node_starts_with_its_params_file_and_stops_on_ctrl_c(processes, package):
    _, config, _ = NODES[package]
    params = INSTALL / package / "share" / package / "config" / config
    assert params.exists(), f"colcon did not install {params}"
    proc = ros2_run(processes, package, "--params-file", str(params), "-p", "qos_depth:=7",
                    "-p", f"calibration:={CALIBRATIONS['mo2cap2']}")
    processes.wait_for_output(proc, "parameters:")
    processes.wait_for_output(proc, "qos_depth")
    assert "= 7" in processes.output(proc)
    assert package in node_names_on_the_graph(expected=[package])
    assert processes.interrupt(proc) == 0, processes.output(proc)
    assert "Traceback" not in processes.output(proc)


SLOW_STARTING_NODE = """
import os, signal, sys, threading, time
from rclpy.node import Node
from ego_msgs_py.node_support import run_node

# A thread started before the node, as torch's are: a Ctrl-C may be delivered to it.
pool = threading.Thread(target=threading.Event().wait, daemon=True)
pool.start()

class SlowStart(Node):
    def __init__(self):
        super().__init__("slow_start")
        print("loading", flush=True)
        signal.pthread_kill(pool.ident, signal.SIGINT)  # Ctrl-C lands while the node is loading
        time.sleep(1.0)
        print("built", flush=True)

sys.exit(run_node(SlowStart))
"""


def test_ctrl_c_while_a_node_starts_is_a_clean_stop_after_it_is_built(processes, tmp_path):
    """A node still loading (torch, priors) when Ctrl-C comes is built undisturbed, then exits 0
    without a traceback: a KeyboardInterrupt raised inside native code during construction
    aborted the estimator (-6), and one re-raised killed the optimiser (-2)."""
    script = tmp_path / "slow_start.py"
    script.write_text(SLOW_STARTING_NODE)
    proc = processes.python(script)
    assert proc.wait(30) == 0, processes.output(proc)
    assert "loading" in processes.output(proc) and "built" in processes.output(proc)
    assert "Traceback" not in processes.output(proc)


FAILING_TAKE_NODE = """
import os, signal, sys
from rclpy.node import Node
from ego_msgs_py.node_support import run_node

class FailingTake(Node):
    def __init__(self):
        super().__init__("failing_take")
        self.create_timer(0.05, self.tick)

    def tick(self):
        if sys.argv[1] == "stopped":
            os.kill(os.getpid(), signal.SIGTERM)  # the stop lands while rclpy takes a message
        raise RuntimeError("Unable to convert call argument '0' to Python object")

sys.exit(run_node(FailingTake))
"""


@pytest.mark.parametrize("case", ["stopped", "not stopped"])
def test_an_error_in_the_spin_is_a_clean_stop_only_when_a_signal_stopped_the_node(processes, tmp_path, case):
    """A SIGINT that lands while rclpy converts a taken message surfaces as pybind11's
    RuntimeError: with a stop under way it ended a restarted estimator with a traceback; the same
    error without a stop must still end the node with it."""
    script = tmp_path / "failing_take.py"
    script.write_text(FAILING_TAKE_NODE)
    proc = processes.python(script, case)
    status = proc.wait(30)
    if case == "stopped":
        assert status == 0 and "Traceback" not in processes.output(proc), processes.output(proc)
    else:
        assert status != 0 and "Unable to convert call argument" in processes.output(proc)


SLOW_IMPORTING_NODE = """
import os, signal, time
print("importing", flush=True)
os.kill(os.getpid(), signal.SIGINT)  # Ctrl-C lands while torch and rclpy are imported
time.sleep(20.0)
print("imported", flush=True)
"""


def test_ctrl_c_while_a_node_is_imported_stops_it_at_once(processes, tmp_path):
    """The node executables import torch and rclpy first, seconds on a busy machine; a Ctrl-C
    then ended them with a traceback and exit -2 (6 of 11 tries beside two busy loops)."""
    (tmp_path / "slow_import.py").write_text(SLOW_IMPORTING_NODE)
    entry = tmp_path / "entry.py"
    entry.write_text(f"import sys\nsys.path.insert(0, {str(tmp_path)!r})\n"
                     "from ego_msgs_py.lifetime import start_node\nstart_node('slow_import')\n")
    proc = processes.python(entry)
    assert proc.wait(15) == 0, processes.output(proc)  # at once: well before the 20 s import ends
    assert "importing" in processes.output(proc) and "imported" not in processes.output(proc)
    assert "Traceback" not in processes.output(proc)


@pytest.mark.parametrize("package", sorted(NODES))
def test_pip_installed_node_starts(processes, package):
    console_script, _, _ = NODES[package]
    calibration = str(CALIBRATIONS["egowholemocap"])
    proc = processes.start([str(VENV_BIN / console_script), "--ros-args", "-p", f"calibration:={calibration}"])
    processes.wait_for_output(proc, repr(calibration))
    assert processes.interrupt(proc) == 0


@pytest.mark.parametrize("package", sorted(NODES))
def test_parameter_of_the_wrong_type_is_one_clear_line(package):
    console_script, _, _ = NODES[package]
    result = subprocess.run([str(VENV_BIN / console_script), "--ros-args", "-p", "qos_depth:=deep"],
                            capture_output=True, text=True, timeout=30)
    assert result.returncode == 2
    assert "parameter 'qos_depth' must be of type int (like its default" in result.stderr
    assert "Traceback" not in result.stderr


def flattened(parameters, prefix=""):
    """Nested YAML parameters as rclpy names them: {"a": {"b": 1}} -> {"a.b": 1}."""
    flat = {}
    for name, value in parameters.items():
        if isinstance(value, dict):
            flat.update(flattened(value, f"{prefix}{name}."))
        else:
            flat[f"{prefix}{name}"] = value
    return flat


@pytest.mark.parametrize("package", sorted(NODES))
def test_config_file_holds_exactly_the_node_defaults(package):
    _, config, defaults = NODES[package]
    data = yaml.safe_load((REPO / "ros_ws" / "src" / package / "config" / config).read_text())
    assert list(data) == [package] and list(data[package]) == ["ros__parameters"]
    assert flattened(data[package]["ros__parameters"]) == defaults


def test_the_estimator_node_runs_the_estimator_as_the_api_and_commands_do():
    from ego_pose_estimator.estimator import DECODING, FLIP_TEST

    assert ESTIMATOR_DEFAULTS["flip_test"] is FLIP_TEST
    assert ESTIMATOR_DEFAULTS["decoding"] == DECODING
