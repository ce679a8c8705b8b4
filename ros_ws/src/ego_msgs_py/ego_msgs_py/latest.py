"""A bounded mailbox that keeps only the newest items (ROS-free): a subscription callback puts,
a worker thread takes them in order, and the backlog never exceeds ``capacity``. When a put
finds it full, the oldest item is dropped and counted as skipped: a few slots absorb the jitter
of a busy machine, one slot gives the newest frame only. With ``max_age_s``, a take also drops
the items that have waited longer than that, all but the newest, and counts them as stale: the
backlog then costs a bounded wait, however long the taker was away."""

import threading
import time
from collections import deque


class NewestQueue:
    def __init__(self, capacity=1, max_age_s=None, clock=time.monotonic):
        if capacity < 1:
            raise ValueError(f"capacity must be at least 1 (got {capacity})")
        if max_age_s is not None and not max_age_s > 0:
            raise ValueError(f"max_age_s must be positive (got {max_age_s})")
        self._items = deque()  # (put time, item)
        self.capacity, self.max_age_s, self._clock = capacity, max_age_s, clock
        self._closed = False
        self._condition = threading.Condition()
        self.received = 0  # every put
        self.skipped = 0   # dropped unseen, the stale ones included
        self.stale = 0     # dropped by a take for having waited over max_age_s

    def put(self, item):
        """Store ``item``; when full, drop (and count) the oldest not taken yet."""
        with self._condition:
            self.received += 1
            if len(self._items) == self.capacity:
                self._items.popleft()
                self.skipped += 1
            self._items.append((self._clock(), item))
            self._condition.notify()

    def take(self, timeout=None):
        """The oldest item kept that has not waited over ``max_age_s`` (else the newest), waiting
        up to ``timeout`` s for one; None on timeout or once closed."""
        with self._condition:
            self._condition.wait_for(lambda: self._items or self._closed, timeout)
            if not self._items or self._closed:
                return None
            if self.max_age_s is not None:
                now = self._clock()
                while len(self._items) > 1 and now - self._items[0][0] > self.max_age_s:
                    self._items.popleft()
                    self.skipped += 1
                    self.stale += 1
            return self._items.popleft()[1]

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
