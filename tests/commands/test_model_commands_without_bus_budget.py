"""The model commands never touch the bus, so they read a config over the CAN bus budget (a
geometry-only design study); the commands that plan for the robot (plc plan, plc check-task) and
plcd still refuse it, naming the file and the budget."""

from __future__ import annotations

import json
import re

import pytest

from plc_ctrl.commands import cli
from plc_ctrl.config import ConfigError, load_config
from tests.conftest import CONFIG_DIR

TASK = str(CONFIG_DIR / "tasks" / "arm_reconfigure.yaml")


@pytest.fixture()
def hot_arm(tmp_path):
    """The five-unit arm at 1000 Hz: 91.9 % of its 1 Mbit/s bus (the budget is 50 %)."""
    text = (CONFIG_DIR / "five_unit_arm.yaml").read_text()
    assert "control_rate_hz: 250" in text
    path = tmp_path / "hot_arm.yaml"
    path.write_text(text.replace("control_rate_hz: 250", "control_rate_hz: 1000"))
    with pytest.raises(ConfigError, match=re.escape(f"{path}: bus: over budget: 91.9 %")):
        load_config(path)
    return str(path)


def run(capsys, argv):
    capsys.readouterr()
    rc = cli.main(argv)
    out, err = capsys.readouterr()
    return rc, out, err


@pytest.mark.parametrize("argv, key", [
    (["fk", "--q-deg", "36", "72", "0", "288", "144"], "position_mm"),
    pytest.param(["ik", "--target-mm", "18.44", "104.69", "69.46"], "reachable",
                 marks=pytest.mark.slow),  # the arm's 10^5-configuration workspace
    (["stiffness", "--q-deg", "0", "36", "72", "0", "0", "--tension-n", "40"], "stiffness_n_per_mm"),
    (["workspace", "--q-deg", "0", "0", "0", "0", "0", "--max-configurations", "100000"], "resolution_mm"),
    (["locate", "--tip-mm", "18.44", "104.69", "69.46", "--known-deg", "36", "72", "?", "288", "144"], "matches"),
])
def test_model_commands_read_a_config_over_the_bus_budget(capsys, hot_arm, argv, key):
    rc, out, err = run(capsys, [argv[0], "--config", hot_arm, *argv[1:], "--json"])
    assert (rc, err) == (0, "")
    assert key in json.loads(out)


@pytest.mark.slow  # matplotlib
def test_fk_plot_reads_the_robot_over_the_bus_budget_too(capsys, hot_arm, tmp_path):
    pytest.importorskip("matplotlib")
    picture = tmp_path / "arm.png"
    rc, out, err = run(capsys, ["fk", "--config", hot_arm, "--q-deg", "0", "0", "0", "0", "0", "--plot",
                                str(picture), "--json"])
    assert (rc, err) == (0, "") and picture.stat().st_size > 0


@pytest.mark.parametrize("argv, prefix", [
    (["plan", "--config", "{cfg}", TASK], "plc plan: "),
    (["check-task", "--config", "{cfg}", TASK], None),  # its prefix: test_error_prefixes.py
])
def test_plan_and_check_task_still_refuse_it(capsys, hot_arm, argv, prefix):
    rc, out, err = run(capsys, [a.format(cfg=hot_arm) for a in argv])
    assert rc == 2 and out == ""
    assert err.count("\n") == 1
    assert f"{hot_arm}: bus: over budget: 91.9 % of 1000000 bit/s" in err
    if prefix:
        assert err.startswith(prefix + f"{hot_arm}: bus: over budget")


def test_the_waiver_ends_with_the_command(capsys, hot_arm):
    rc, _, _ = run(capsys, ["fk", "--config", hot_arm, "--q-deg", "0", "0", "0", "0", "0"])
    assert rc == 0
    with pytest.raises(ConfigError, match="over budget"):
        load_config(hot_arm)
