"""The robot's hierarchical machine and the joints' machine: what runs, and what is drawn."""

from __future__ import annotations

import math
import re
import shutil

import pytest
from transitions.extensions import HierarchicalMachine

from plc_ctrl.commands import cli, diagram
from plc_ctrl.config import load_config
from plc_ctrl.control.goals import MoveJoint, Reconfigure, Wait
from plc_ctrl.control.goals.registry import goal_states
from plc_ctrl.control.states import MOVE_PHASES, RobotModel, make_robot_machine

from tests.conftest import ROOT, config_path, lockstep


def _nested_names() -> list[str]:
    m = make_robot_machine(RobotModel())
    assert isinstance(m, HierarchicalMachine)
    return m.get_nested_state_names()


def test_executing_holds_one_child_per_goal_kind_with_the_move_phases():
    names = set(_nested_names())
    for kind, phases in goal_states().items():
        assert f"EXECUTING_{kind}" in names
        assert {f"EXECUTING_{kind}_{p}" for p in phases} <= names
    assert {"EXECUTING_RECONFIGURE_RELEASE", "EXECUTING_RECONFIGURE_ROTATE", "EXECUTING_RECONFIGURE_LOCK",
            "EXECUTING_RECONFIGURE_VERIFY"} <= names
    assert MOVE_PHASES == ["RELEASE", "ROTATE", "LOCK", "VERIFY"]


@pytest.mark.slow
def test_robot_states_lists_the_nested_states_as_entered():
    cfg = load_config(config_path("five_unit_arm.yaml"))
    r, _, _ = lockstep(cfg, [MoveJoint("arm", 2, math.radians(36)), Wait(0.1),
                             Reconfigure("arm", (0.0,) * 5)])
    states = r["robot_states"]
    assert states[:5] == ["CONNECTING", "CONFIGURING", "ENABLING", "PREPARING", "IDLE"]
    one_move = ["EXECUTING_RECONFIGURE", "EXECUTING_RECONFIGURE_RELEASE", "EXECUTING_RECONFIGURE_ROTATE",
                "EXECUTING_RECONFIGURE_LOCK", "EXECUTING_RECONFIGURE_VERIFY"]
    assert states[5:10] == one_move
    assert states[10] == "EXECUTING_WAIT"
    assert states[11:16] == one_move  # joint 2 back to 0°
    assert states[16:] == ["IDLE", "STOPPING", "STOPPED"]
    assert r["state"] == "STOPPED"


def test_the_diagrams_are_drawn_from_the_machines_the_controller_runs():
    text = diagram.mermaid("robot")
    assert "stateDiagram-v2" in text
    drawn = set(re.findall(r'state "[A-Z]+" as ([A-Z_]+)', text))
    assert drawn == set(_nested_names())
    joint = diagram.mermaid("joint")
    assert set(re.findall(r'state "([A-Z]+)"', joint)) == {"LOCKED", "LOOSENING", "FREE", "ROTATING", "LOCKING"}
    assert "LOCKED --> LOOSENING: release" in joint


def test_docs_state_machine_md_is_current():
    path = ROOT / "docs" / "state_machine.md"
    text = path.read_text()
    assert diagram.render_doc(text) == text, "docs/state_machine.md is stale: run tools/gen_docs.py"


def test_docs_staleness_is_noticed():
    text = (ROOT / "docs" / "state_machine.md").read_text().replace("EXECUTING_RECONFIGURE_VERIFY", "X", 1)
    assert diagram.render_doc(text) != text


def test_plc_diagram_mermaid_by_default_with_the_robot_named(capsys):
    assert cli.main(["diagram", "--config", str(config_path("gripper.yaml"))]) == 0
    out = capsys.readouterr().out
    assert out.count("stateDiagram-v2") == 2
    assert "gripper: robot" in out and "left joints 1–3, right joints 1–3" in out


def test_plc_diagram_dot_source_needs_only_the_python_package(tmp_path):
    import graphviz  # noqa: F401  (the plots extra brings it: make installs it)
    out = tmp_path / "m.dot"
    assert cli.main(["diagram", "--format", "dot", "--machine", "joint", "--out", str(out)]) == 0
    src = out.read_text()
    assert src.startswith("digraph") and "LOCKING -> LOCKED" in src


def test_plc_diagram_svg_says_what_is_missing_or_draws(tmp_path, capsys, monkeypatch):
    out = tmp_path / "m.svg"
    if shutil.which("dot") is not None:
        assert cli.main(["diagram", "--format", "svg", "--out", str(out)]) == 0
        assert b"<svg" in out.read_bytes()
    monkeypatch.setattr(shutil, "which", lambda name: None)  # as on a machine without Graphviz
    assert cli.main(["diagram", "--format", "png", "--out", str(out)]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("plc diagram: --format png needs Graphviz's dot program")
    assert "\n" not in err


def test_plc_diagram_image_needs_out(capsys):
    assert cli.main(["diagram", "--format", "svg"]) == 2
    assert "needs --out FILE" in capsys.readouterr().err
