"""Busy loops beside a measurement (`egomocap bench --load N`, `make test-under-load`): each keeps
one core busy while the ``with`` block runs, and dies with its parent whatever ends it (a
parent-death signal, as the graph's nodes have), so a killed measurement leaves no loop behind."""

import subprocess
import sys

from ego_msgs_py.lifetime import child_environment

BUSY_LOOP = "from ego_msgs_py.lifetime import die_with_parent\ndie_with_parent()\nwhile True:\n    pass\n"


class BusyLoops:
    """``count`` busy-loop processes, started on entering and ended on leaving."""

    def __init__(self, count):
        if count < 0:
            raise ValueError(f"the number of busy loops must not be negative (got {count})")
        self.count = count
        self._processes = []

    def __enter__(self):
        self._processes = [subprocess.Popen([sys.executable, "-c", BUSY_LOOP], env=child_environment())
                           for _ in range(self.count)]
        return self

    def __exit__(self, *exc):
        for process in self._processes:
            process.kill()
        for process in self._processes:
            process.wait()
        self._processes = []

    @property
    def pids(self):
        return [process.pid for process in self._processes]
