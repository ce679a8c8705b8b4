"""Test harness: loopback-only DDS on a ROS_DOMAIN_ID of this run's own, and process cleanup.

The environment is set at import, before any test imports rclpy, so this process and every child
process it starts share it. The domain id is claimed with an exclusive lock held for the whole
session, so two `make test` runs at once get different domains and never see each other.
"""

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from egomocap.data.paths import FULL_DATA_HINT, full_data_candidates
from egomocap.runs.ros_env import claim_domain_id, localhost_environment

from data_files import CALIBRATIONS, FULL_DATA_FOUND, REPO
from proc_table import all_pids, running, state_and_parent

DOMAIN = claim_domain_id()
os.environ.update(localhost_environment(DOMAIN.domain_id))


@pytest.fixture(scope="session")
def camera():
    """The Mo2Cap2 rig's fisheye camera (a module may define its own)."""
    from ego_msgs_py.fisheye import FisheyeCamera

    return FisheyeCamera.from_file(CALIBRATIONS["mo2cap2"])


@pytest.fixture(scope="session")
def priors():
    """The shipped local and global motion priors."""
    from ego_global_optimizer.priors import load_motion_prior

    return load_motion_prior("shipped", "local"), load_motion_prior("shipped", "global")


def _full_data_missing():
    searched = ", ".join(map(str, full_data_candidates()))
    return f"the full development data set is absent (searched {searched}): {FULL_DATA_HINT}"


def pytest_configure(config):
    from ego_msgs_py.lifetime import answer_ctrl_c

    answer_ctrl_c()  # run as a background job, the suite would hand an ignored SIGINT to all it starts
    config.addinivalue_line("markers", "full_data: needs the full development data set, not only data/")
    config.addinivalue_line("markers", "ros: starts ROS processes that talk over real DDS (nodes, bag play and "
                                       "record, the live graph); every test using the `processes` fixture has it")
    config.addinivalue_line("markers", "slow: takes over about 10 s on 2 cores (a training, a render, an eval run)")
    if not FULL_DATA_FOUND and os.environ.get("EGOMOCAP_REQUIRE_FULL_DATA") == "1":
        raise pytest.UsageError(f"EGOMOCAP_REQUIRE_FULL_DATA=1, but {_full_data_missing()}")


@pytest.hookimpl(tryfirst=True)  # before `-m` deselects by marker
def pytest_collection_modifyitems(config, items):
    for item in items:
        if "processes" in getattr(item, "fixturenames", ()):
            item.add_marker(pytest.mark.ros)
    if FULL_DATA_FOUND:
        return
    skip = pytest.mark.skip(reason="needs the full data set (egomocap data fetch, or ../shared/data)")
    for item in items:
        if item.get_closest_marker("full_data"):
            item.add_marker(skip, append=False)


def pytest_report_header(config):
    return [f"ROS_DOMAIN_ID={DOMAIN.domain_id} ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST",
            f"full data set: {FULL_DATA_FOUND or 'absent, its tests are skipped: ' + _full_data_missing()}"]


def pytest_unconfigure(config):
    DOMAIN.release()


@pytest.fixture(params=sorted(CALIBRATIONS), ids=sorted(CALIBRATIONS))
def calibration_path(request):
    return CALIBRATIONS[request.param]


TEST_MARK = "EGOMOCAP_TEST_PROCESS_OF"  # in every process a test starts, by whatever means


def processes_marked(mark):
    """Live processes (pid -> command line) whose environment carries ``TEST_MARK=mark``."""
    found = {}
    needle = f"{TEST_MARK}={mark}".encode()
    for pid in all_pids():
        if pid == os.getpid():
            continue
        try:
            if needle not in Path(f"/proc/{pid}/environ").read_bytes().split(b"\0") or not running(pid):
                continue
            found[pid] = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace").strip()
        except OSError:  # gone meanwhile, or not ours to read
            continue
    return found


def clean_fastdds_shared_memory():
    """SIGKILLed Fast DDS participants leave their shared-memory files behind."""
    subprocess.run([str(Path(sys.executable).parent / "fastdds"), "shm", "clean"], capture_output=True, check=False)


def signal_masks(pid="self", tid=None):
    """SigBlk and SigIgn of a process (or of one of its threads), as text."""
    path = Path(f"/proc/{pid}/task/{tid}/status") if tid else Path(f"/proc/{pid}/status")
    try:
        lines = path.read_text().splitlines()
    except OSError:
        return "gone"
    return ", ".join(line.replace("\t", " ") for line in lines if line.startswith(("SigBlk", "SigIgn")))


def sigint_reaches_the_test_process():
    """Whether SIGINT is neither blocked nor ignored in the main thread, from which tests start
    their processes: a child inherits both, and would not stop on Ctrl-C."""
    status = Path(f"/proc/self/task/{threading.main_thread().native_id}/status").read_text()
    fields = dict(line.split(":\t", 1) for line in status.splitlines() if ":\t" in line)
    bit = 1 << (signal.SIGINT - 1)
    return not (int(fields["SigBlk"], 16) & bit or int(fields["SigIgn"], 16) & bit)


@pytest.fixture(autouse=True)
def no_process_outlives_its_test(request):
    """Every process a test starts (directly, through egomocap, or a node's launcher) must have
    exited when the test ends. What is left is killed, so it cannot disturb the next test, and
    the test fails naming it."""
    mark = f"{os.getpid()}-{request.node.nodeid}"
    os.environ[TEST_MARK] = mark
    yield
    del os.environ[TEST_MARK]
    deadline = time.monotonic() + 10.0  # for processes that are stopping on their own
    while (left := processes_marked(mark)) and time.monotonic() < deadline:
        time.sleep(0.1)
    if not sigint_reaches_the_test_process():
        masks = signal_masks(tid=threading.main_thread().native_id)
        signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})
        signal.signal(signal.SIGINT, signal.default_int_handler)
        pytest.fail(f"the test left SIGINT blocked or ignored in the test process ({masks}); restored", pytrace=False)
    if left:
        for pid in left:
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        clean_fastdds_shared_memory()
        pytest.fail("processes left running after the test (killed): "
                    + "; ".join(f"{pid} {command}" for pid, command in sorted(left.items())), pytrace=False)


class ProcessGroup:
    """Child processes of one test, each in its own session; all stopped at teardown."""

    def __init__(self, log_dir):
        self._log_dir = log_dir
        self._procs = []

    def start(self, argv, env=None, name=None):
        name = name or Path(argv[0]).name
        log = open(self._log_dir / f"{name}-{len(self._procs)}.log", "w+")
        proc = subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT, env=env or os.environ.copy(),
                                start_new_session=True, cwd=REPO)
        proc.log = log
        self._procs.append(proc)
        return proc

    def python(self, *args, env=None, name=None):
        return self.start([sys.executable, *map(str, args)], env=env, name=name)

    @staticmethod
    def output(proc):
        proc.log.flush()
        proc.log.seek(0)
        return proc.log.read()

    def wait_for_output(self, proc, text, timeout=60):
        """Wait until ``text`` is in the process's output; fails with the output if the process
        exits first or the time runs out."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and text not in self.output(proc):
            assert proc.poll() is None, self.output(proc)
            time.sleep(0.1)
        assert text in self.output(proc), self.output(proc)

    def interrupt(self, proc, timeout=30):
        """SIGINT (what Ctrl-C sends) to the process's session, then the exit status; the whole
        tree is SIGKILLed after ``timeout``."""
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGINT)
        try:
            return proc.wait(timeout)
        except subprocess.TimeoutExpired:
            masks = signal_masks(proc.pid)
            os.kill(proc.pid, signal.SIGUSR1)  # egomocap dumps its threads' stacks (faulthandler)
            try:
                proc.wait(2.0)
            except subprocess.TimeoutExpired:
                pass
            self.kill_tree(proc)
            pytest.fail(f"{proc.args[0]} did not stop within {timeout} s of SIGINT ({masks}); its output:\n"
                        + self.output(proc)[-6000:], pytrace=False)

    @staticmethod
    def descendants(pid):
        """The pids below ``pid`` in the process tree."""
        children = {}
        for child in all_pids():
            found = state_and_parent(child)
            if found is not None:
                children.setdefault(found[1], []).append(child)
        found, todo = [], [pid]
        while todo:
            for child in children.get(todo.pop(), ()):
                found.append(child)
                todo.append(child)
        return found

    def kill_tree(self, proc):
        for pid in [proc.pid, *self.descendants(proc.pid)]:
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        proc.wait()
        clean_fastdds_shared_memory()

    def stop_all(self):
        for proc in self._procs:
            if proc.poll() is None:
                try:
                    self.interrupt(proc, timeout=15)
                except pytest.fail.Exception:
                    pass
            proc.log.close()


@pytest.fixture
def processes(tmp_path):
    group = ProcessGroup(tmp_path)
    yield group
    group.stop_all()
