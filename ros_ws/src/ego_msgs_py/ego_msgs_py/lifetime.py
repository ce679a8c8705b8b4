"""Child processes that never outlive the process that started them (ROS-free).

A parent starts a child with :func:`child_environment`; the child calls :func:`die_with_parent`
first thing. That sets the child's parent-death signal (Linux ``prctl(PR_SET_PDEATHSIG)``), so
the kernel sends it SIGTERM however the parent ends, SIGKILL included, and the child stops as on
Ctrl-C (rclpy handles SIGTERM like SIGINT). A parent that died before the call is caught by
comparing the parent's pid. The variable is removed from the child's environment, so its own
children are asked again, by it.

The kernel ties the signal to the parent *thread* that forked: start such children from a thread
that lives as long as they should (the main thread, as the launcher, demo and tests do).
"""

import ctypes
import importlib
import os
import signal
import sys
import threading

PARENT_PID_VARIABLE = "EGOMOCAP_DIE_WITH_PARENT"
_PR_SET_PDEATHSIG = 1


def child_environment(env=None):
    """A copy of ``env`` (default os.environ) that asks the child to die with this process."""
    env = dict(os.environ if env is None else env)
    env[PARENT_PID_VARIABLE] = str(os.getpid())
    return env


def answer_ctrl_c():
    """Make SIGINT raise KeyboardInterrupt whatever the parent left. A background job of a
    non-interactive shell (``cmd &`` in a script, a CI runner) starts with SIGINT and SIGQUIT
    ignored, every child inherits that, and a launcher would then never stop on Ctrl-C."""
    _answer_ctrl_c_with(signal.default_int_handler)


def _answer_ctrl_c_with(handler):
    if threading.current_thread() is threading.main_thread():  # only it may set handlers
        signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})
        signal.signal(signal.SIGINT, handler)


class DeferredCtrlC:
    """From its construction until :meth:`release`, a Ctrl-C in this process is only recorded
    (``pressed``); after it, the next one raises KeyboardInterrupt. A node is built under it.

    A KeyboardInterrupt lands wherever the main thread runs Python next, and inside a callback
    from native code during construction (torch, rclpy's pybind11 layer) it aborted the process
    (exit -6, "terminate called after throwing pybind11::error_already_set", beside two busy
    loops). Blocking SIGINT instead is not enough: a thread started before the block (torch's)
    still receives it, and Python runs the handler in the main thread whatever its mask."""

    def __init__(self):
        self.pressed = False
        _answer_ctrl_c_with(self._record)

    def _record(self, signum, frame):
        self.pressed = True

    def release(self):
        answer_ctrl_c()


def die_with_parent(signum=signal.SIGTERM):
    """If this process was started with :func:`child_environment`, receive ``signum`` when the
    parent ends; stop at once if it has already gone. Elsewhere than on Linux, nothing."""
    expected = os.environ.pop(PARENT_PID_VARIABLE, None)
    if not expected or not sys.platform.startswith("linux"):
        return
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.prctl(_PR_SET_PDEATHSIG, int(signum), 0, 0, 0) != 0:
        raise OSError(ctypes.get_errno(), "prctl(PR_SET_PDEATHSIG) failed")
    if os.getppid() != int(expected):
        os.kill(os.getpid(), signum)


def start_node(module_name, args=None):
    """The body of a node executable's entry point: import ``module_name`` (the node, with torch
    and rclpy) and run its ``main``, which starts rclpy and builds the node.

    Until rclpy starts, a Ctrl-C ends the process at once with status 0: there is nothing to clean
    up yet, and a KeyboardInterrupt in those seconds of imports on a busy machine ended it with a
    traceback and exit -2 (6 of 11 Ctrl-Cs 0.5-4 s after starting the optimiser beside two busy
    loops). From rclpy's start until the node is built, it is deferred (node_support.run_node).
    """
    die_with_parent()
    _answer_ctrl_c_with(lambda signum, frame: exit_process(0))
    importlib.import_module(module_name).main(args)


def exit_process(status):
    """End the process with ``status`` at once, after flushing its output: the interpreter's own
    teardown of torch and rclpy takes seconds on a loaded machine, beyond the launcher's stop
    budget (egomocap.runs.graph.STOP_TIMEOUT_S)."""
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(status)
