"""Real DDS between real processes on loopback, and isolation between concurrent runs."""

import json
import os
import subprocess
import sys
from pathlib import Path

from egomocap.runs.ros_env import claim_domain_id, localhost_environment

PEER = Path(__file__).parents[1] / "dds_peer.py"
COUNT = 5


def result_of(processes, proc, timeout):
    proc.wait(timeout)
    lines = [line for line in processes.output(proc).splitlines() if line.startswith("{")]
    assert lines, f"no result from subscriber:\n{processes.output(proc)}"
    return json.loads(lines[-1])


def test_image_pose_array_and_marker_array_cross_process(processes):
    assert os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
    subscriber = processes.python(PEER, "subscribe", "--count", COUNT, "--timeout", 40, name="subscriber")
    publisher = processes.python(PEER, "publish", "--count", COUNT, "--timeout", 40, name="publisher")
    result = result_of(processes, subscriber, timeout=60)
    assert publisher.wait(30) == 0, processes.output(publisher)
    assert result["wrong"] == []
    assert result["received"] == {name: list(range(COUNT)) for name in ("image", "pose_array", "marker_array")}


def test_another_runs_domain_sees_none_of_our_messages(processes):
    """A subscriber on a concurrent run's domain gets only that run's messages (100..104), none
    of ours (0..4), though it is up and listening while ours are published."""
    other = claim_domain_id()  # what a concurrent `make test` would hold
    try:
        assert other.domain_id != int(os.environ["ROS_DOMAIN_ID"])
        their_env = localhost_environment(other.domain_id)
        theirs = processes.python(PEER, "subscribe", "--count", COUNT, "--timeout", 60, name="theirs", env=their_env)
        ours = processes.python(PEER, "subscribe", "--count", COUNT, "--timeout", 40, name="ours")
        our_publisher = processes.python(PEER, "publish", "--count", COUNT, "--timeout", 40, name="our_publisher")
        assert len(result_of(processes, ours, timeout=60)["received"]["image"]) == COUNT
        assert our_publisher.wait(30) == 0, processes.output(our_publisher)
        assert theirs.poll() is None, processes.output(theirs)
        their_publisher = processes.python(PEER, "publish", "--count", COUNT, "--first-index", 100, "--timeout", 40,
                                           name="their_publisher", env=their_env)
        their_result = result_of(processes, theirs, timeout=60)
        assert their_publisher.wait(30) == 0, processes.output(their_publisher)
        expected = list(range(100, 100 + COUNT))
        assert their_result == {"received": {"image": expected, "pose_array": expected, "marker_array": expected},
                                "wrong": []}
    finally:
        other.release()


def test_domain_claims_are_exclusive_across_processes(tmp_path):
    held = claim_domain_id(lock_dir=tmp_path, ids=range(1, 4))
    code = ("import sys; from egomocap.runs.ros_env import claim_domain_id; "
            f"print(claim_domain_id(lock_dir={str(tmp_path)!r}, ids=range(1, 4)).domain_id)")
    second = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert (held.domain_id, int(second.stdout)) == (1, 2)
    held.release()
    third = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert int(third.stdout) == 1  # a released (or crashed) holder frees its id
