"""Helpers shared by the graph's nodes (rclpy only; the cores stay ROS-free)."""

import re
import signal
import sys
import threading
import time

from rclpy.exceptions import InvalidParameterTypeException
from rclpy.executors import ExternalShutdownException


class ParameterError(ValueError):
    """A node parameter with a value the node cannot use."""


def declare_parameters(node, defaults):
    """Declare every parameter of ``defaults`` (name -> default) and return name -> value.

    The values come from ``--ros-args -p`` / ``--params-file`` where given; a value of another
    type than the default's raises :class:`ParameterError` naming the parameter.
    """
    values = {}
    for name, default in defaults.items():
        try:
            values[name] = node.declare_parameter(name, default).value
        except InvalidParameterTypeException as err:
            raise ParameterError(
                f"parameter '{name}' must be of type {type(default).__name__} "
                f"(like its default {default!r}): {err}") from None
    return values


def log_parameters(node, values):
    width = max(len(name) for name in values)
    lines = [f"  {name.ljust(width)} = {value!r}" for name, value in sorted(values.items())]
    node.get_logger().info("parameters:\n" + "\n".join(lines))


class ThrottledLog:
    """Log each kind of problem at most once per ``period_s``, with how many of that kind were
    not logged since: rclpy's throttling is per call site, which would hide a second kind of
    error behind the first. A message's kind is its text without the numbers in it."""

    def __init__(self, logger, period_s=2.0):
        self.logger, self.period_s = logger, period_s
        self._last = {}  # kind -> (time logged, suppressed since)
        self._lock = threading.Lock()

    def error(self, text):
        text = self._admit(text)
        if text:
            self.logger.error(text)  # rclpy fixes a call site's severity: one call site per level

    def warning(self, text):
        text = self._admit(text)
        if text:
            self.logger.warning(text)

    def _admit(self, text):
        """The text to log now, or None while its kind is throttled."""
        kind = re.sub(r"\d+(\.\d+)?", "#", text)
        now = time.monotonic()
        with self._lock:
            logged, suppressed = self._last.get(kind, (None, 0))
            if logged is not None and now - logged < self.period_s:
                self._last[kind] = (logged, suppressed + 1)
                return None
            self._last[kind] = (now, 0)
        return text + (f" ({suppressed} more like it not logged)" if suppressed else "")


def shut_down(rclpy):
    """``rclpy.try_shutdown()``, which races rclpy's own handling of SIGINT and SIGTERM: that may
    shut the context down between the check and the call, and the call then raises."""
    try:
        rclpy.try_shutdown()
    except Exception:
        if rclpy.ok():
            raise


def run_node(node_class, args=None):
    """Start rclpy, build ``node_class()`` and spin it until Ctrl-C or an external shutdown.

    Returns the process exit status: 0 after a clean shutdown, 2 when the node rejected its
    parameters (a one-line message on stderr, no traceback).
    """
    import rclpy

    from ego_msgs_py.lifetime import DeferredCtrlC, die_with_parent

    die_with_parent()  # a launcher that dies, however, takes its nodes with it
    ctrl_c = DeferredCtrlC()  # a Ctrl-C while the node starts (loading a model, say) stops it once built
    rclpy.init(args=args)
    try:
        node = node_class()
    except ParameterError as err:
        print(f"{node_class.__name__}: error: {err}", file=sys.stderr)
        shut_down(rclpy)
        return 2
    except Exception:
        # SIGINT or SIGTERM while starting shuts the context down (rclpy's handler), and whatever
        # rcl call came next fails: a clean stop, not an error.
        if rclpy.ok():
            raise
        shut_down(rclpy)
        return 0
    try:
        ctrl_c.release()
        if not ctrl_c.pressed:
            rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except RuntimeError:
        # A SIGINT or SIGTERM landing while rclpy converts a taken message surfaced as pybind11's
        # "Unable to convert call argument" (an estimator stopped mid-stream, 1 in 3 suites): a
        # clean stop once rclpy's handler has shut the context down; anything else is an error.
        if not _context_shut_down(rclpy):
            raise
    finally:
        _ignore_further_ctrl_c()
        node.destroy_node()
        shut_down(rclpy)
    return 0


def _context_shut_down(rclpy, timeout_s=2.0):
    """Whether rclpy's context is (or within ``timeout_s`` becomes) shut down: rclpy's signal
    handler does it from its own thread, so it may trail the exception a signal caused."""
    deadline = time.monotonic() + timeout_s
    while rclpy.ok():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.01)
    return True


def _ignore_further_ctrl_c():
    """From here on SIGINT is ignored: rclpy's handler may end the spin through the context before
    Python raises the same Ctrl-C's KeyboardInterrupt, which then lands in the clean-up (and the
    process died of SIGINT, 1 in 10 stops on a loaded machine). The launcher kills what lingers."""
    try:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    except KeyboardInterrupt:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
