"""docs/reference.md against the code, so that the page cannot drift: every command and option of
the argparse parsers, every node parameter with its default, every topic of ego_msgs_py.topics,
the keys of the committed report files, and every public name importable."""

import argparse
import importlib
import json
import re

import pytest

from egomocap.cli import build_parser

from data_files import REPO
from reference_doc import code_names, report_keys, table_of, tables


def leaf_commands(parser, path=()):
    """(("bag", "make"), parser), ... for every command that runs."""
    subcommands = [action for action in parser._actions if isinstance(action, argparse._SubParsersAction)]
    if not subcommands:
        yield path, parser
        return
    for name, sub in subcommands[0].choices.items():
        yield from leaf_commands(sub, path + (name,))


def parser_options(parser):
    names = set()
    for action in parser._actions:
        if isinstance(action, argparse._HelpAction):
            continue
        names.add(max(action.option_strings, key=len) if action.option_strings else (action.metavar or action.dest))
    return names


def test_every_command_and_option_is_in_the_reference():
    documented = {heading: rows for heading, rows in tables().items() if heading.startswith("`egomocap ")}
    commands = {f"`egomocap {' '.join(path)}`": parser for path, parser in leaf_commands(build_parser())}
    assert sorted(set(commands) - set(documented)) == [], "commands missing from docs/reference.md"
    assert sorted(set(documented) - set(commands)) == [], "docs/reference.md lists commands that do not exist"
    for heading, parser in commands.items():
        listed = {code_names(row[0])[0] for row in documented[heading]}
        assert listed == parser_options(parser), heading


def _as_written(value):
    if isinstance(value, bool):
        return str(value).lower()
    return '""' if value == "" else str(value)


@pytest.mark.parametrize("executable, module", [("ego-pose-estimator", "ego_pose_estimator.node"),
                                                ("ego-global-optimizer", "ego_global_optimizer.node")])
def test_every_node_parameter_and_its_default_is_in_the_reference(executable, module):
    defaults = importlib.import_module(module).DEFAULT_PARAMETERS
    rows = table_of(f"`{executable}` parameters")
    listed = {code_names(name)[0]: re.sub(r"^`(.*)`$", r"\1", default) for name, default, _ in rows}
    assert sorted(listed) == sorted(defaults)
    assert listed == {name: _as_written(value) for name, value in defaults.items()}


def test_every_topic_is_in_the_reference():
    from ego_msgs_py import topics

    names = {value for name, value in vars(topics).items() if name.isupper() and isinstance(value, str) and value.startswith("/")}
    assert {code_names(row[0])[0] for row in table_of("Topics")} == names


@pytest.mark.parametrize("report, example", [
    ("BENCH.json", "docs/benchmark/BENCH.json"),
    ("REPORT.json", "docs/benchmark/REPORT.json"),
    ("summary.json", "docs/demo_summary.json"),
    ("estimator.json", "ros_ws/src/ego_pose_estimator/ego_pose_estimator/models/estimator.json"),
    ("ESTIMATOR.json", "docs/estimator/ESTIMATOR.json"),
])
def test_the_committed_reports_hold_only_documented_keys(report, example):
    """The committed reports may come from an older run (a key added since is missing); the tests
    that write each report check its keys in full (:func:`reference_doc.check_report_keys`)."""
    keys, _ = report_keys(report)
    written = set(json.loads((REPO / example).read_text()))
    assert sorted(written - keys) == [], f"{example}: keys that docs/reference.md does not list under {report}"


def test_every_public_name_imports():
    for module_cell, names in table_of("Public Python API"):
        for module_name in code_names(module_cell):
            module = importlib.import_module(module_name)
            missing = [name for name in code_names(names) if not hasattr(module, name)]
            assert missing == [], f"{module_name} lacks {missing}"
