"""A bad input to a model command, plc plan, plc check-task, plc experiment or plc diagram is one
line on stderr, ``plc <subcommand>: <what>: <why>``, and exit 2 (before: some said ``plc: …``)."""

from __future__ import annotations

import argparse

import pytest

from plc_ctrl.commands import cli, plans
from tests.conftest import CONFIG_DIR

ARM = str(CONFIG_DIR / "five_unit_arm.yaml")
TASK = str(CONFIG_DIR / "tasks" / "arm_reconfigure.yaml")
MISSING = "no_such_config.yaml"
UNREADABLE = f"{MISSING}: cannot read: No such file or directory"


@pytest.mark.parametrize("argv, line", [
    (["fk", "--config", ARM, "--q-deg", "0", "0"], "plc fk: --q-deg: expected 5 angles for chain 'arm', got 2"),
    (["fk", "--config", MISSING, "--q-deg", "0"], f"plc fk: {UNREADABLE}"),
    (["ik", "--config", ARM, "--target-mm", "0", "0", "inf"],
     "plc ik: --target-mm: values must be finite numbers, got [0.0, 0.0, inf]"),
    (["workspace", "--config", ARM, "--max-configurations", "0"],
     "plc workspace: --max-configurations: must be in [1, 50000000], got 0"),
    (["stiffness", "--config", ARM, "--q-deg", "0", "0", "0", "0", "0", "--tension-n", "500"],
     "plc stiffness: --tension-n: 500 N is above the maximum tendon tension of chain 'arm' (60 N, joint 1's tendon)"),
    (["locate", "--config", ARM, "--tip-mm", "1", "2", "3", "--known-deg", "1", "?", "?", "?", "?"],
     "plc locate: --known-deg: joint 1: 1 deg is not on a tooth (a multiple of 36 deg, 10 teeth)"),
    (["plan", "--config", MISSING, TASK], f"plc plan: {UNREADABLE}"),
    (["plan", "--config", ARM, "no_such_task.yaml"], "plc plan: no_such_task.yaml: cannot read: No such file or directory"),
    (["experiment", "bench-push", "--config", MISSING], f"plc experiment bench-push: {UNREADABLE}"),
    (["experiment", "bench-push", "--curve-points", "-3"],
     "plc experiment bench-push: --curve-points: must be in [0, 1e+06], got -3"),
    (["diagram", "--config", MISSING], f"plc diagram: {UNREADABLE}"),
    (["diagram", "--format", "png"], "plc diagram: --format png needs --out FILE"),
])
def test_bad_input_is_one_line_named_by_its_subcommand(capsys, argv, line):
    capsys.readouterr()
    assert cli.main(argv) == 2
    out, err = capsys.readouterr()
    assert out == "" and err == line + "\n"


def test_diagram_out_that_cannot_be_written_names_it(capsys, tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("")
    capsys.readouterr()
    assert cli.main(["diagram", "--machine", "joint", "--out", str(blocker / "x.md")]) == 2
    err = capsys.readouterr().err
    assert err == f"plc diagram: --out {blocker / 'x.md'}: cannot write: Not a directory\n"


@pytest.mark.parametrize("argv, line", [
    (["--config", MISSING, TASK], f"plc check-task: {UNREADABLE}"),
    (["--config", ARM, "no_such_task.yaml"], "plc check-task: no_such_task.yaml: cannot read: No such file or directory"),
])
def test_check_task_says_plc_check_task(capsys, argv, line):
    """plans.check_task, the command cli.py is to register (see test_check_task_chains.py)."""
    parser = argparse.ArgumentParser(prog="plc")
    plans.register_check_task(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["check-task", *argv])
    capsys.readouterr()
    assert args.func(args) == 2
    out, err = capsys.readouterr()
    assert out == "" and err == line + "\n"


def test_a_cache_under_a_file_names_the_option_and_the_file(capsys, tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("")
    cache = blocker / "ws.npz"
    capsys.readouterr()
    assert cli.main(["ik", "--config", str(CONFIG_DIR / "gripper.yaml"), "--chain", "left", "--target-mm", "1", "2",
                     "3", "--cache", str(cache)]) == 2
    assert capsys.readouterr().err == f"plc ik: --cache {cache}: {blocker} is not a directory\n"
