"""Helpers shared by the graph's nodes (rclpy only; the cores stay ROS-free)."""

import sys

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


def run_node(node_class, args=None):
    """Start rclpy, build ``node_class()`` and spin it until Ctrl-C or an external shutdown.

    Returns the process exit status: 0 after a clean shutdown, 2 when the node rejected its
    parameters (a one-line message on stderr, no traceback).
    """
    import rclpy

    rclpy.init(args=args)
    try:
        node = node_class()
    except ParameterError as err:
        print(f"{node_class.__name__}: error: {err}", file=sys.stderr)
        rclpy.try_shutdown()
        return 2
    except (KeyboardInterrupt, Exception):
        # Ctrl-C while the node was starting (loading a model, say) invalidates the context, and
        # whatever rcl call came next fails: a clean stop, not an error.
        if rclpy.ok():
            raise
        rclpy.try_shutdown()
        return 0
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0
