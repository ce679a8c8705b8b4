"""The node graph from the pip install: both nodes as separate processes with the parameter files
of their packages, the same files the launch file of a full ROS install passes.

:class:`NodeGraph` starts, watches and stops the nodes; `egomocap launch` is it in the
foreground (each node's output prefixed with its name, Ctrl-C stops both), and `egomocap demo`
and `egomocap bench` run it around a bag. ROS has no ``ros2 launch`` on PyPI, hence this.
"""

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import ego_global_optimizer
import ego_pose_estimator
from ego_msgs_py.lifetime import child_environment

PACKAGES = ("ego_pose_estimator", "ego_global_optimizer")
EXECUTABLES = {"ego_pose_estimator": "ego-pose-estimator", "ego_global_optimizer": "ego-global-optimizer"}
PARAMS_FILES = {  # config/ of each package, beside its Python package (ros_ws/src/<package>/)
    "ego_pose_estimator": Path(ego_pose_estimator.__file__).resolve().parents[1] / "config/pose_estimator.yaml",
    "ego_global_optimizer": Path(ego_global_optimizer.__file__).resolve().parents[1] / "config/global_optimizer.yaml",
}
# What each node logs once it subscribes and publishes.
READY_LOG = {"ego_pose_estimator": "estimating", "ego_global_optimizer": "optimising"}
# Ctrl-C or SIGTERM to the launcher: how long the nodes get to stop cleanly, together, before
# they are killed (the bound is 5 s in all, on a loaded machine too).
STOP_TIMEOUT_S = 4.0


def executable(package):
    path = Path(sys.executable).parent / EXECUTABLES[package]
    if not path.exists():
        raise OSError(f"{path}: the node executable is not installed (run `make install`)")
    return path


def node_command(package, calibration, params_files=(), parameters=None):
    """The argv of one node: its package's parameter file, then ``params_files``, then
    ``calibration`` (the estimator's only: the optimiser works in the heatmap camera; None: the
    estimator takes the camera from CameraInfo) and ``parameters`` (name -> value) as ``-p`` overrides."""
    default = PARAMS_FILES[package]
    if not default.is_file():
        raise OSError(f"{default}: the parameter file of {package} is missing")
    argv = [str(executable(package)), "--ros-args", "--params-file", str(default)]
    for extra in params_files:
        if not Path(extra).is_file():
            raise OSError(f"{extra}: no such parameter file")
        argv += ["--params-file", str(extra)]
    if calibration and package == "ego_pose_estimator":
        argv += ["-p", f"calibration:={calibration}"]
    for name, value in (parameters or {}).items():
        argv += ["-p", f"{name}:={_ros_value(value)}"]
    return argv


def _ros_value(value):
    if isinstance(value, bool):
        return "true" if value else "false"
    return str(value)


class NodeProcess:
    """One node process: its output goes to ``log_file`` (and to ``echo`` with a name prefix),
    which is also where :meth:`output` reads it back, so a long run holds none of it in memory.
    A log folder used before keeps the earlier runs' logs; :meth:`output` reads only this one's."""

    def __init__(self, package, argv, env, log_file, echo=None):
        self.package, self.argv, self.env = package, argv, env
        self.log_file, self.echo = Path(log_file), echo
        self._log_start = self.log_file.stat().st_size if self.log_file.exists() else 0
        self.proc = None
        self.starts = 0

    def start(self):
        # A process group of its own: the terminal's Ctrl-C reaches the launcher only, which stops
        # the nodes in order; the parent-death signal stops them if the launcher dies otherwise.
        self.proc = subprocess.Popen(self.argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                     env=child_environment(self.env), process_group=0, text=True, bufsize=1)
        self.starts += 1
        threading.Thread(target=self._read, args=(self.proc,), daemon=True).start()

    def _read(self, proc):
        with open(self.log_file, "a") as log:
            for line in proc.stdout:
                log.write(line)
                log.flush()
                if self.echo is not None:
                    try:
                        self.echo(f"[{self.package}] {line}")
                    except OSError:  # the terminal went away (SIGHUP): keep logging to the file
                        self.echo = None

    def output(self):
        """Everything the node has written since this object was made (all its starts)."""
        if not self.log_file.exists():
            return ""
        with open(self.log_file, "rb") as log:
            log.seek(self._log_start)
            return log.read().decode(errors="replace")

    def running(self):
        return self.proc is not None and self.proc.poll() is None

    def interrupt(self):
        """SIGINT to the node's process group: a clean rclpy shutdown."""
        if self.running():
            os.killpg(self.proc.pid, signal.SIGINT)

    def finish(self, deadline):
        """Wait for the node until ``deadline`` (time.monotonic), then SIGKILL it; the exit status."""
        if self.proc is None:
            return None
        try:
            self.proc.wait(max(deadline - time.monotonic(), 0.0))
        except subprocess.TimeoutExpired:
            os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait()
        return self.proc.returncode

    def stop(self, timeout=STOP_TIMEOUT_S):
        """SIGINT, then SIGKILL after ``timeout``; the exit status."""
        self.interrupt()
        return self.finish(time.monotonic() + timeout)


class NodeGraph:
    """Both nodes, started with :func:`node_command`; a context manager that stops them on exit.

    ``parameters`` maps a package name to its ``-p`` overrides; ``env`` is the processes'
    environment (the caller's own by default); logs go to ``log_dir/<package>.log``.
    """

    def __init__(self, calibration, log_dir, parameters=None, params_files=None, env=None, echo=None):
        if calibration and not Path(calibration).is_file():
            raise OSError(f"calibration {calibration}: no such file")
        self.log_dir = Path(log_dir)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        parameters, params_files = parameters or {}, params_files or {}
        env = dict(os.environ if env is None else env, PYTHONUNBUFFERED="1")
        self.nodes = {package: NodeProcess(package, node_command(package, calibration, params_files.get(package, ()),
                                                                 parameters.get(package)),
                                           env, self.log_dir / f"{package}.log", echo)
                      for package in PACKAGES}

    def start(self, timeout=60.0):
        """Start both nodes and wait until each is subscribed and publishing."""
        for node in self.nodes.values():
            node.start()
        for package in PACKAGES:
            self.wait_ready(package, timeout)
        return self

    def wait_ready(self, package, timeout=60.0):
        node = self.nodes[package]
        deadline = time.monotonic() + timeout
        while READY_LOG[package] not in node.output():
            if not node.running():
                raise RuntimeError(f"{package} exited with status {node.proc.returncode} while starting:\n"
                                   f"{node.output()[-2000:]}")
            if time.monotonic() > deadline:
                raise RuntimeError(f"{package} not ready after {timeout:.0f} s:\n{node.output()[-2000:]}")
            time.sleep(0.05)

    def restart(self, package, timeout=60.0):
        """Stop one node and start it again (the other keeps running)."""
        node = self.nodes[package]
        node.stop()
        ready_before = node.output().count(READY_LOG[package])
        node.start()
        deadline = time.monotonic() + timeout
        while node.output().count(READY_LOG[package]) <= ready_before:
            if not node.running() or time.monotonic() > deadline:
                raise RuntimeError(f"{package} did not come back:\n{node.output()[-2000:]}")
            time.sleep(0.05)

    def exited(self):
        """Packages whose node has exited: (package, status) pairs."""
        return [(p, n.proc.returncode) for p, n in self.nodes.items() if n.proc is not None and not n.running()]

    def stop(self, timeout=STOP_TIMEOUT_S):
        """Stop both at once, killing what has not stopped after ``timeout``; exit statuses by package."""
        for node in self.nodes.values():
            node.interrupt()
        deadline = time.monotonic() + timeout
        return {package: node.finish(deadline) for package, node in self.nodes.items()}

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.stop()




def parse_overrides(items, option):
    """``NAME:=VALUE`` strings -> {name: value} (values as ROS parses them, so left as text)."""
    values = {}
    for item in items or ():
        name, sep, value = item.partition(":=")
        if not sep or not name:
            raise ValueError(f"{option} {item!r}: expected NAME:=VALUE")
        values[name] = value
    return values


def input_parameters(input_type):
    from ego_msgs_py import topics

    topic = topics.IMAGE_COMPRESSED if input_type == "compressed" else topics.IMAGE_RAW
    return {"input_type": input_type, "input_topic": topic}
