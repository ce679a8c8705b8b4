"""The Linux process table (/proc), as the harness and the process tests read it."""

from pathlib import Path


def all_pids():
    return [int(entry.name) for entry in Path("/proc").iterdir() if entry.name.isdigit()]


def state_and_parent(pid):
    """(state letter, parent pid) of ``pid``, or None once it has gone. The command name in
    /proc/PID/stat is in parentheses and may hold spaces: the fields are read after it."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return fields[0], int(fields[1])


def running(pid):
    """Whether ``pid`` exists and has not exited (a zombie, not yet reaped, has)."""
    found = state_and_parent(pid)
    return found is not None and found[0] != "Z"
