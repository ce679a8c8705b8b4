"""An rclpy node inside a test process, in a context of its own (the nodes under test are other
processes), spun only while a test waits for something."""

import time

import rclpy


class InTestNode:
    def __init__(self, name):
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node(name, context=self.context)
        self.executor = rclpy.executors.SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def spin_until(self, condition, timeout):
        """Spin until ``condition()`` holds or ``timeout`` s pass; the condition's last value."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and not condition():
            self.executor.spin_once(timeout_sec=0.02)
        return condition()

    def close(self):
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.shutdown(context=self.context)


class TopicListener(InTestNode):
    """An in-test node that collects the messages of one topic, spun in a thread of its own, for
    tests that wait on another process (a bag play). ``others`` ({topic: message class}) are
    subscribed too, unread, so that a play that waits for subscribers finds them."""

    def __init__(self, msg_class, topic, depth=5000, others=None):
        import threading

        from ego_msgs_py import topics

        super().__init__("topic_listener")
        self.received = []
        self.node.create_subscription(msg_class, topic, self.received.append, topics.qos(depth))
        for name, cls in (others or {}).items():
            self.node.create_subscription(cls, name, lambda msg: None, topics.qos(depth))
        self.done = threading.Event()
        self.thread = threading.Thread(target=self._spin)
        self.thread.start()

    def _spin(self):
        while not self.done.is_set():
            self.executor.spin_once(timeout_sec=0.05)

    def wait_for(self, count, timeout):
        """Wait until ``count`` messages came or ``timeout`` s passed."""
        deadline = time.monotonic() + timeout
        while len(self.received) < count and time.monotonic() < deadline:
            time.sleep(0.05)

    def close(self):
        self.done.set()
        self.thread.join()
        super().close()
