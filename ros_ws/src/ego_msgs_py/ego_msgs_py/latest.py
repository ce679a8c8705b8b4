"""A bounded mailbox that keeps only the newest items (ROS-free): a subscription callback puts,
a worker thread takes them in order, and the backlog never exceeds ``capacity``. When a put
finds it full, the oldest item is dropped and counted as skipped: a few slots absorb the jitter
of a busy machine, one slot gives the newest frame only."""

import threading
from collections import deque


class NewestQueue:
    def __init__(self, capacity=1):
        if capacity < 1:
            raise ValueError(f"capacity must be at least 1 (got {capacity})")
        self._items = deque()
        self.capacity = capacity
        self._closed = False
        self._condition = threading.Condition()
        self.received = 0  # every put
        self.skipped = 0

    def put(self, item):
        """Store ``item``; when full, drop (and count) the oldest not taken yet."""
        with self._condition:
            self.received += 1
            if len(self._items) == self.capacity:
                self._items.popleft()
                self.skipped += 1
            self._items.append(item)
            self._condition.notify()

    def take(self, timeout=None):
        """The oldest item kept, waiting up to ``timeout`` s; None on timeout or once closed."""
        with self._condition:
            self._condition.wait_for(lambda: self._items or self._closed, timeout)
            if not self._items or self._closed:
                return None
            return self._items.popleft()

    def __len__(self):
        with self._condition:
            return len(self._items)

    @property
    def closed(self):
        return self._closed

    def close(self):
        """Wake and release every waiting :meth:`take` (it returns None from now on)."""
        with self._condition:
            self._closed = True
            self._items.clear()
            self._condition.notify_all()
