"""The suite beside a CPU hog (`make test-under-load`): busy-loop processes that this script
starts and ends, then `make test` several times in a row; each run's time and pytest summary.

    python tests/under_load.py [--hogs 2] [--runs 2] [--log-dir under_load_logs]

Exit status 0 only when every run passed. The busy loops die with this script whatever ends it
(a parent-death signal, as the graph's nodes have); the suite's session goes with it on Ctrl-C
or SIGTERM.
"""

import argparse
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

from ego_msgs_py.lifetime import PARENT_PID_VARIABLE
from egomocap.runs.load import BusyLoops

REPO = Path(__file__).resolve().parent.parent
SUMMARY = re.compile(r"^=*\s*(.*\b(?:passed|failed|error)\b.* in [\d.]+s.*?)\s*=*$", re.MULTILINE)


def main(argv=None):
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))  # run the clean-up as on Ctrl-C
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--hogs", type=int, default=2, help="busy-loop processes beside the suite (default 2)")
    parser.add_argument("--runs", type=int, default=2, help="`make test` runs in a row (default 2)")
    parser.add_argument("--log-dir", default=str(REPO / "under_load_logs"), help="each run's full output")
    args = parser.parse_args(argv)
    logs = Path(args.log_dir)
    logs.mkdir(parents=True, exist_ok=True)
    results = []
    with BusyLoops(args.hogs):
        for run in range(1, args.runs + 1):
            log = logs / f"run{run}.log"
            began = time.monotonic()
            # Not a child_environment: make and pytest do not take part, and every process the
            # suite starts would see a parent other than this one and stop at once.
            env = {k: v for k, v in os.environ.items() if k != PARENT_PID_VARIABLE}
            with open(log, "w") as out:
                suite = subprocess.Popen(["make", "-C", str(REPO), "test"], stdout=out, stderr=subprocess.STDOUT,
                                         env=env, start_new_session=True)
                try:
                    status = suite.wait()
                finally:  # Ctrl-C or SIGTERM here: the suite's whole session goes too
                    if suite.poll() is None:
                        os.killpg(suite.pid, signal.SIGTERM)
                        suite.wait()
            seconds = time.monotonic() - began
            found = SUMMARY.findall(log.read_text())
            results.append((run, status, seconds, found[-1] if found else "no pytest summary"))
            print(f"under load ({args.hogs} busy loops): run {run}: exit {status}, {seconds:.0f} s: "
                  f"{results[-1][3]} (log {log})", flush=True)
    return 0 if all(status == 0 for _, status, _, _ in results) else 1


if __name__ == "__main__":
    sys.exit(main())
