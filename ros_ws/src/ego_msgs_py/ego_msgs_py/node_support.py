"""Helpers shared by the graph's nodes (rclpy only; the cores stay ROS-free)."""

from rclpy.executors import ExternalShutdownException


def declare_parameters(node, defaults):
    """Declare every parameter of ``defaults`` (name -> default) and return name -> value.

    The values come from ``--ros-args -p`` / ``--params-file`` where given; a value of the wrong
    type is rejected by rclpy with an error naming the parameter.
    """
    values = {}
    for name, default in defaults.items():
        values[name] = node.declare_parameter(name, default).value
    return values


def log_parameters(node, values):
    width = max(len(name) for name in values)
    lines = [f"  {name.ljust(width)} = {value!r}" for name, value in sorted(values.items())]
    node.get_logger().info("parameters:\n" + "\n".join(lines))


def spin_until_shutdown(node):
    """Spin ``node`` until Ctrl-C or an external shutdown, then clean up without a traceback."""
    import rclpy

    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
