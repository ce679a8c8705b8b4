"""A node of this process that watches the graph (the demo, the bench, the soak, the tests).

:class:`GraphProbe` joins ``env``'s ROS domain (DDS reads its discovery settings from the
environment only, so this process takes them over) and spins in a thread of its own. It counts
subscriptions, takes the stamps of the topics it is asked to watch with their receive times (raw
CDR, nothing deserialised) and keeps both nodes' ``/diagnostics``, so that a caller can wait for
events rather than for fixed times: :meth:`wait_for_subscriptions` before a bag plays,
:meth:`wait_until_settled` after it, until every frame played has come out or been counted.
"""

import os
import struct
import threading
import time
from collections import deque

from ego_msgs_py import topics

REPORTS_KEPT = 1000  # /diagnostics reports held: minutes of both nodes at 1 s
# What the optimiser's totals are; its other figures (rates, times) change from report to report.
OPTIMIZER_TOTALS = ("frames_in", "frames_out", "frames_pending", "halves_waiting", "unmatched_halves",
                    "out_of_order_frames", "refused_inputs")


def header_stamp_ns(cdr):
    """The header stamp of a serialised stamped message (CDR: 4 bytes of encapsulation, then
    std_msgs/Header's int32 sec and uint32 nanosec)."""
    sec, nanosec = struct.unpack_from("<iI", cdr, 4)
    return sec * 10**9 + nanosec


class GraphProbe:
    def __init__(self, env, name="egomocap_probe"):
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.executors import SingleThreadedExecutor

        os.environ.update({k: env[k] for k in ("ROS_AUTOMATIC_DISCOVERY_RANGE", "FASTRTPS_DEFAULT_PROFILES_FILE")
                           if k in env})
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=int(env.get("ROS_DOMAIN_ID", 0)))
        self.node = rclpy.create_node(f"{name}_{os.getpid()}", context=self.context, start_parameter_services=False)
        self._lock = threading.Lock()
        self._stamps = {}        # topic -> {stamp ns: first receive time, monotonic ns}
        # (receive time, monotonic s; status name; {key: float}): a few minutes of both nodes' reports,
        # more than any settle needs, so that a long soak does not keep them all
        self._reports = deque(maxlen=REPORTS_KEPT)
        self.node.create_subscription(DiagnosticArray, topics.DIAGNOSTICS, self._on_diagnostics, topics.qos(50))
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._thread = threading.Thread(target=self.executor.spin, name=name, daemon=True)
        self._thread.start()

    # ------------------------------------------------------------------ what it watches

    def watch(self, msg_type, topic, depth):
        """Take the stamp and receive time of every message on ``topic`` from now on."""
        with self._lock:
            self._stamps.setdefault(topic, {})

        def receive(cdr):
            now = time.monotonic_ns()
            with self._lock:
                self._stamps[topic].setdefault(header_stamp_ns(cdr), now)

        self.node.create_subscription(msg_type, topic, receive, topics.qos(depth), raw=True)

    def subscribe_only(self, msg_type, topic, depth):
        """A subscription that takes nothing in: a player waiting for N subscribers counts it."""
        self.node.create_subscription(msg_type, topic, lambda cdr: None, topics.qos(depth), raw=True)

    def take(self, topic):
        """What came on a watched ``topic`` since the last take, {stamp ns: receive monotonic ns}."""
        with self._lock:
            taken, self._stamps[topic] = self._stamps[topic], {}
        return taken

    def count(self, topic):
        with self._lock:
            return len(self._stamps[topic])

    def _on_diagnostics(self, msg):
        from ego_msgs_py.convert import diagnostics_figures

        now = time.monotonic()
        with self._lock:
            for name, figures in diagnostics_figures(msg).items():
                self._reports.append((now, name, figures))

    def latest(self, status_name):
        """The last figures reported under ``status_name`` (topics.ESTIMATOR_STATUS, ...), or None."""
        with self._lock:
            for _, name, figures in reversed(self._reports):
                if name == status_name:
                    return figures
        return None

    # ------------------------------------------------------------------ waits

    def wait_until(self, condition, timeout, poll_s=0.05):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if condition():
                return True
            time.sleep(poll_s)
        return condition()

    def wait_for_subscriptions(self, expected, timeout):
        """Until each topic of ``expected`` ({topic: count}) has that many subscriptions; False at
        the timeout."""
        return self.wait_until(lambda: all(self.node.count_subscribers(t) >= n for t, n in expected.items()),
                               timeout)

    def settled(self, since):
        """Whether both nodes have finished what came before ``since`` (monotonic s), from their
        reports received after it: the estimator's last two reports equal, with no frame queued,
        and after the first of them two of the optimiser's, equal in their totals, with no frame
        pending and no half-frame waiting for its partner. The estimator's last outputs were sent before its first idle report, so the
        optimiser had them a report period before its second."""
        with self._lock:
            reports = [(t, name, figures) for t, name, figures in self._reports if t >= since]
        estimator = [(t, f) for t, name, f in reports if name == topics.ESTIMATOR_STATUS]
        if len(estimator) < 2 or estimator[-1][1] != estimator[-2][1] or estimator[-1][1].get("frames_queued"):
            return False
        idle_since = estimator[-2][0]
        optimizer = [[f.get(key) for key in OPTIMIZER_TOTALS] for t, name, f in reports
                     if name == topics.OPTIMIZER_STATUS and t > idle_since]
        waiting = [OPTIMIZER_TOTALS.index(key) for key in ("frames_pending", "halves_waiting")]
        return (len(optimizer) >= 2 and optimizer[-1] == optimizer[-2]
                and not any(optimizer[-1][i] for i in waiting))

    def wait_until_settled(self, since, timeout):
        """Wait until :meth:`settled`; False at the timeout (a node down, say)."""
        return self.wait_until(lambda: self.settled(since), timeout, poll_s=0.1)

    def close(self):
        import rclpy

        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.shutdown(context=self.context)
        self._thread.join(5)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
