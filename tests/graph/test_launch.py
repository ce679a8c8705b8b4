"""`egomocap launch`: both nodes from the pip install with their packaged parameter files, on the
graph until Ctrl-C; the launch file of full ROS installs passes the same files."""

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from test_nodes import node_names_on_the_graph

from egomocap.runs.graph import PARAMS_FILES, NodeProcess, node_command, parse_overrides

from data_files import CALIBRATIONS, REPO
from proc_table import running

pytestmark = pytest.mark.ros

EGOMOCAP = Path(sys.executable).parent / "egomocap"


def test_launch_starts_both_nodes_and_stops_them_on_ctrl_c(processes, tmp_path):
    proc = processes.start([str(EGOMOCAP), "launch", "--calibration", str(CALIBRATIONS["mo2cap2"]),
                            "--input-type", "compressed", "--optimizer-param", "threads:=2",
                            "--log-dir", str(tmp_path)])
    processes.wait_for_output(proc, "both nodes running", timeout=60)
    names = node_names_on_the_graph(expected=["ego_pose_estimator", "ego_global_optimizer"])
    assert {"ego_pose_estimator", "ego_global_optimizer"} <= set(names)
    output = processes.output(proc)
    assert "[ego_pose_estimator]" in output and "estimating compressed images" in output
    assert "[ego_global_optimizer]" in output and re.search(r"\bthreads +=\s*2\b", output)  # names padded alike
    assert processes.interrupt(proc) == 0, processes.output(proc)
    assert "stopped (ego_pose_estimator 0, ego_global_optimizer 0)" in processes.output(proc)
    assert (tmp_path / "ego_global_optimizer.log").read_text().count("parameters:") == 1


def alive(pids):
    """Those of ``pids`` still running (zombies count as gone)."""
    return [pid for pid in pids if running(pid)]


@pytest.mark.parametrize("signum", [signal.SIGHUP, signal.SIGTERM, signal.SIGKILL], ids=lambda s: s.name)
def test_no_node_outlives_the_launcher_whatever_signal_ends_it(processes, tmp_path, signum):
    """A closed terminal (SIGHUP), a kill (SIGTERM) or a hard kill (SIGKILL, which the launcher
    cannot handle: the nodes' parent-death signal stops them) ends the nodes too."""
    proc = processes.start([str(EGOMOCAP), "launch", "--calibration", str(CALIBRATIONS["mo2cap2"]),
                            "--log-dir", str(tmp_path)])
    processes.wait_for_output(proc, "both nodes running", timeout=60)
    nodes = processes.descendants(proc.pid)
    assert len(nodes) == 2
    os.kill(proc.pid, signum)  # the launcher alone, as a terminal or `kill` would
    status = proc.wait(30)
    deadline = time.monotonic() + 30
    while alive(nodes) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert alive(nodes) == [], processes.output(proc)
    if signum == signal.SIGKILL:
        assert status == -signal.SIGKILL
    else:
        assert status == 0, processes.output(proc)
        assert "stopped (ego_pose_estimator 0, ego_global_optimizer 0)" in processes.output(proc)
    for package in ("ego_pose_estimator", "ego_global_optimizer"):  # a clean rclpy shutdown each time
        assert "Traceback" not in (tmp_path / f"{package}.log").read_text()


def test_ctrl_c_stops_a_launch_started_with_sigint_ignored(processes, tmp_path):
    """What a background job of a script gets (`egomocap launch &`, a CI runner): SIGINT and
    SIGQUIT ignored, inherited by every child. Ctrl-C must still stop the launcher and its nodes."""
    proc = processes.start(["sh", "-c", 'trap "" INT QUIT; exec "$@"', "sh", str(EGOMOCAP), "launch",
                            "--calibration", str(CALIBRATIONS["mo2cap2"]), "--log-dir", str(tmp_path)], name="launch")
    processes.wait_for_output(proc, "both nodes running", timeout=60)
    nodes = processes.descendants(proc.pid)
    assert processes.interrupt(proc) == 0, processes.output(proc)
    assert "stopped (ego_pose_estimator 0, ego_global_optimizer 0)" in processes.output(proc)
    assert alive(nodes) == []


def test_a_reused_log_folder_does_not_count_an_earlier_runs_lines(tmp_path):
    """The launcher waits for each node's ready line in its log. A log folder used before (the
    default one is) holds the last run's ready lines; they made a second launch report both nodes
    running at once, and a Ctrl-C then caught the nodes still starting (exit 1)."""
    log = tmp_path / "ego_global_optimizer.log"
    log.write_text("[INFO] [ego_global_optimizer]: optimising (the last run)\n")
    node = NodeProcess("ego_global_optimizer", [sys.executable, "-c", "print('optimising (this run)')"],
                       dict(os.environ), log)
    assert node.output() == ""
    node.start()
    assert node.proc.wait(60) == 0
    deadline = time.monotonic() + 60
    while "this run" not in node.output() and time.monotonic() < deadline:
        time.sleep(0.05)
    assert node.output() == "optimising (this run)\n"
    assert log.read_text().startswith("[INFO] [ego_global_optimizer]: optimising (the last run)")


def test_launch_reports_a_node_that_will_not_start_in_one_line(tmp_path):
    result = subprocess.run([str(EGOMOCAP), "launch", "--calibration", str(CALIBRATIONS["mo2cap2"]),
                             "--optimizer-param", "segment_overlap:=12", "--log-dir", str(tmp_path)],
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 1
    assert "egomocap launch: error: ego_global_optimizer exited with status 2 while starting" in result.stderr
    assert "overlap must be in [0, 10)" in result.stderr and "Traceback" not in result.stderr


def test_launch_refuses_a_missing_calibration_or_params_file(tmp_path):
    for args, message in ((["--calibration", "/no/such.json"], "calibration /no/such.json: no such file"),
                          (["--calibration", str(CALIBRATIONS["mo2cap2"]), "--estimator-params-file", "/no/p.yaml"],
                           "/no/p.yaml: no such parameter file")):
        result = subprocess.run([str(EGOMOCAP), "launch", *args, "--log-dir", str(tmp_path)],
                                capture_output=True, text=True, timeout=60)
        assert result.returncode == 2 and message in result.stderr, result.stderr


def test_node_commands_use_the_packaged_parameter_files_like_the_launch_file():
    launch_file = (REPO / "ros_ws/src/ego_global_optimizer/launch/ego_mocap.launch.py").read_text()
    for package, path in PARAMS_FILES.items():
        assert path == REPO / "ros_ws" / "src" / package / "config" / path.name
        assert f'"{path.name}"' in launch_file
        argv = node_command(package, "/cal.json", parameters={"threads": 1, "reliable_input": False})
        assert argv[1:4] == ["--ros-args", "--params-file", str(path)]
        # The optimiser needs no calibration: /ego/heatmaps is over the heatmap camera.
        calibration = ["-p", "calibration:=/cal.json"] if package == "ego_pose_estimator" else []
        assert argv[4:] == [*calibration, "-p", "threads:=1", "-p", "reliable_input:=false"]
        assert "calibration:=" not in " ".join(node_command(package, None))
    assert parse_overrides(["a:=1", "b:=x:=y"], "--p") == {"a": "1", "b": "x:=y"}
    with pytest.raises(ValueError, match="expected NAME:=VALUE"):
        parse_overrides(["a=1"], "--estimator-param")


def test_soak_replays_the_bag_through_the_graph_and_accounts_for_every_frame(tmp_path):
    out = tmp_path / "soak"
    result = subprocess.run([str(EGOMOCAP), "soak", "--minutes", "5", "--replays", "2", "--seconds", "4",
                             "--out", str(out)],
                            capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stdout + result.stderr
    summary = json.loads((out / "soak.json").read_text())
    assert summary["replays_done"] == 2 and len(summary["replays"]) == 2
    assert all(r["frames_in"] == 100 for r in summary["replays"])
    # Whatever the machine's load: a frame either comes out or is counted as skipped.
    assert summary["lost_uncounted"] == 0
    assert summary["frames_out"] + summary["skipped_by_estimator"] == 100 * summary["replays_done"]
    assert set(summary["rss_growth_after_warmup_mb"]) == {"ego_pose_estimator", "ego_global_optimizer"}
    assert all(mb > 100 for _, sample in summary["rss_mb"] for mb in sample.values())
    assert "| lost without being counted" in result.stdout
