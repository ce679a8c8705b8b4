"""A one-slot mailbox that keeps only the newest item (ROS-free): a subscription callback puts,
a worker thread takes, and a backlog never builds up. What is overwritten before it was taken is
counted as skipped."""

import threading


class LatestOnly:
    def __init__(self):
        self._item, self._full, self._closed = None, False, False
        self._condition = threading.Condition()
        self.skipped = 0

    def put(self, item):
        """Store ``item``, replacing (and counting) one not taken yet."""
        with self._condition:
            if self._full:
                self.skipped += 1
            self._item, self._full = item, True
            self._condition.notify()

    def take(self, timeout=None):
        """The newest item, waiting up to ``timeout`` s; None on timeout or once closed."""
        with self._condition:
            self._condition.wait_for(lambda: self._full or self._closed, timeout)
            if not self._full:
                return None
            item, self._item, self._full = self._item, None, False
            return item

    def close(self):
        """Wake and release every waiting :meth:`take` (it returns None from now on)."""
        with self._condition:
            self._closed, self._item, self._full = True, None, False
            self._condition.notify_all()
