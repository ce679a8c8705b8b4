"""What the image installs with pip, from the project's own lists (no second list to drift).

    python3 python_requirements.py pyproject.toml constraints.txt constraints-overrides.txt OUT_DIR

writes ``OUT_DIR/requirements.txt``: the dependencies of pyproject.toml except the ROS 2 packages
(``ros-jazzy-*``: the ros:jazzy image has them from apt), plus colcon for the build; and
``OUT_DIR/constraints.txt``: constraints.txt with the few pins of constraints-overrides.txt
replaced (each with its reason there).
"""

import re
import sys
import tomllib
from pathlib import Path

APT_PROVIDED_PREFIX = "ros-jazzy-"
BUILD_TOOLS = ("colcon-common-extensions",)  # from pyproject's dev extra, pinned in constraints.txt


def canonical(name):
    return re.sub(r"[-_.]+", "-", name).lower()


def requirement_name(requirement):
    return canonical(re.split(r"[\s<>=!~;\[]", requirement.strip(), maxsplit=1)[0])


def pins(lines):
    """name -> the constraint line, for ``name==version`` lines (comments and blanks skipped)."""
    found = {}
    for line in lines:
        line = line.split("#", 1)[0].strip()
        if line:
            found[requirement_name(line)] = line
    return found


def requirements(pyproject):
    project = tomllib.loads(Path(pyproject).read_text())["project"]
    wanted = [r for r in project["dependencies"] if not requirement_name(r).startswith(APT_PROVIDED_PREFIX)]
    dev = {requirement_name(r): r for r in project["optional-dependencies"]["dev"]}
    return wanted + [dev[canonical(tool)] for tool in BUILD_TOOLS]


def merged_constraints(constraints, overrides):
    replaced = pins(Path(overrides).read_text().splitlines())
    base = pins(Path(constraints).read_text().splitlines())
    unknown = sorted(set(replaced) - set(base))
    if unknown:
        raise SystemExit(f"{overrides}: {', '.join(unknown)} not pinned in {constraints}")
    return [replaced.get(name, line) for name, line in base.items()]


def main(pyproject, constraints, overrides, out_dir):
    out = Path(out_dir)
    (out / "requirements.txt").write_text("\n".join(requirements(pyproject)) + "\n")
    (out / "constraints.txt").write_text("\n".join(merged_constraints(constraints, overrides)) + "\n")


if __name__ == "__main__":
    if len(sys.argv) != 5:
        raise SystemExit(__doc__)
    main(*sys.argv[1:])
