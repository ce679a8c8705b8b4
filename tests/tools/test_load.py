"""The busy loops of `bench --load` and `make test-under-load`: they run while their block runs,
end with it, and die with their parent when it is killed outright."""

import os
import signal
import subprocess
import sys
import time

import pytest

from egomocap.runs.load import BusyLoops


def alive(pid):
    """Whether ``pid`` runs (a zombie, dead but not yet reaped, does not)."""
    try:
        with open(f"/proc/{pid}/stat") as stat:
            return stat.read().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def wait_until(condition, timeout=30.0):
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.05)
    return True


def cpu_seconds(pid):
    fields = open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def test_the_loops_spin_while_the_block_runs_and_end_with_it():
    with BusyLoops(2) as loops:
        assert len(loops.pids) == 2 and all(alive(pid) for pid in loops.pids)
        assert wait_until(lambda: all(cpu_seconds(pid) > 0.2 for pid in loops.pids))  # busy, not asleep
        pids = loops.pids
    assert not any(alive(pid) for pid in pids) and loops.pids == []
    with BusyLoops(0) as none:
        assert none.pids == []
    with pytest.raises(ValueError, match="must not be negative"):
        BusyLoops(-1)


def test_the_loops_die_with_a_parent_killed_outright():
    parent = subprocess.Popen([sys.executable, "-c",
                               "import time\nfrom egomocap.runs.load import BusyLoops\n"
                               "with BusyLoops(2) as loops:\n    print(*loops.pids, flush=True)\n    time.sleep(600)\n"],
                              stdout=subprocess.PIPE, text=True)
    try:
        pids = [int(pid) for pid in parent.stdout.readline().split()]
        assert len(pids) == 2 and all(alive(pid) for pid in pids)
        parent.send_signal(signal.SIGKILL)  # no clean-up runs: the parent-death signal must end them
        parent.wait()
        assert wait_until(lambda: not any(alive(pid) for pid in pids))
    finally:
        parent.kill()
        parent.wait()
