"""The ROS environment of everything this project starts on one machine: tests, demo, benchmarks.

DDS stays on loopback (these machines have a second network interface that default discovery
would multicast on), large images go through a 16 MiB shared-memory segment, and each run gets a
ROS_DOMAIN_ID of its own so that two runs at once never see each other's messages.
"""

import fcntl
import os
import sys
import tempfile
from pathlib import Path

from egomocap.data.paths import FASTDDS_PROFILE

# Fast DDS maps domain ids to UDP ports; 1..100 stays clear of the default 0 and of port overflow.
DOMAIN_IDS = range(1, 101)


class DomainLease:
    """An exclusive claim on a ROS_DOMAIN_ID, held until :meth:`release` or process exit."""

    def __init__(self, domain_id, lock_file):
        self.domain_id = domain_id
        self._lock_file = lock_file

    def release(self):
        if self._lock_file is not None:
            self._lock_file.close()  # closing drops the flock
            self._lock_file = None


def claim_domain_id(lock_dir=None, ids=DOMAIN_IDS):
    """Claim the first free domain id with a non-blocking exclusive flock on a lock file.

    A crashed holder's lock vanishes with its process, so no stale claim outlives a run.
    """
    lock_dir = Path(lock_dir or tempfile.gettempdir())
    for domain_id in ids:
        lock_file = open(lock_dir / f"egomocap-ros-domain-{domain_id}.lock", "w")
        try:
            fcntl.flock(lock_file, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            lock_file.close()
            continue
        return DomainLease(domain_id, lock_file)
    raise RuntimeError(f"no free ROS_DOMAIN_ID in {ids.start}..{ids.stop - 1} (lock files in {lock_dir})")


def localhost_environment(domain_id, base=None):
    """A copy of ``base`` (default os.environ) set up for loopback-only DDS on ``domain_id``."""
    env = dict(os.environ if base is None else base)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["ROS_DOMAIN_ID"] = str(domain_id)
    env.pop("ROS_LOCALHOST_ONLY", None)  # deprecated in Jazzy; would conflict with the range
    env["FASTRTPS_DEFAULT_PROFILES_FILE"] = str(FASTDDS_PROFILE)
    # ament_index look-ups (message type support) find the ROS wheels under the venv's prefix.
    prefixes = [p for p in env.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    if sys.prefix not in prefixes:
        prefixes.append(sys.prefix)
    env["AMENT_PREFIX_PATH"] = os.pathsep.join(prefixes)
    env["PYTHONUNBUFFERED"] = "1"
    return env
