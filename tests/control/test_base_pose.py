"""A chain's base pose in the robot frame: FK, IK, locate, loads and the --json tip share it."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import yaml

from plc_ctrl.commands import cli
from plc_ctrl.config import ConfigError, load_config, parse_config
from plc_ctrl.control.lever import first_overload
from plc_ctrl.control.goals import DeclaredLoad
from plc_ctrl.model.kinematics import rpy_matrix
from plc_ctrl.sim.loads import ExternalLoad

from tests.conftest import config_path, enabled_sim


def gripper():
    return load_config(config_path("gripper.yaml"))


def test_the_gripper_fingers_face_each_other_across_their_gap():
    cfg = gripper()
    left, right = cfg.chain("left").geometry(), cfg.chain("right").geometry()
    _, tl = left.robot_fk(np.zeros(3))
    _, tr = right.robot_fk(np.zeros(3))
    assert tl == pytest.approx([-12.7042, 0.0, 57.2958], abs=1e-3)
    assert tr == pytest.approx([12.7042, 0.0, 57.2958], abs=1e-3)  # the mirror image
    # the chain frames are as they were: the model did not move
    assert left.fk(np.zeros(3))[1] == pytest.approx(right.fk(np.zeros(3))[1])


def test_rpy_is_roll_then_pitch_then_yaw_about_fixed_axes():
    R = rpy_matrix(0.0, 0.0, math.pi / 2)
    assert R @ np.array([1.0, 0, 0]) == pytest.approx([0.0, 1.0, 0.0], abs=1e-12)
    R = rpy_matrix(math.pi / 2, 0.0, math.pi / 2)  # x-roll first, then the yaw
    assert R @ np.array([0, 1.0, 0]) == pytest.approx([0.0, 0.0, 1.0], abs=1e-12)


def test_fk_ik_and_locate_speak_the_robot_frame(capsys):
    cfg_path = str(config_path("gripper.yaml"))
    assert cli.main(["fk", "--config", cfg_path, "--chain", "right", "--q-deg", "36", "72", "0", "--json"]) == 0
    tip = json.loads(capsys.readouterr().out)["position_mm"]
    assert tip[0] > 0  # on the right finger's side of the palm
    assert cli.main(["ik", "--config", cfg_path, "--chain", "right", "--target-mm", *map(str, tip), "--json"]) == 0
    ik = json.loads(capsys.readouterr().out)
    assert ik["q_deg"] == [36.0, 72.0, 0.0] and ik["error_mm"] < 1e-9 and ik["position_mm"] == pytest.approx(tip)
    assert cli.main(["locate", "--config", cfg_path, "--chain", "right", "--tip-mm", *map(str, tip),
                     "--tolerance-mm", "0.1", "--known-deg", "36", "?", "0", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["q_deg"] == [36.0, 72.0, 0.0]


def test_loads_are_given_in_the_robot_frame():
    """Mirror images: a push toward the palm's centre on each finger opens them alike."""
    cfg = gripper()
    sim = enabled_sim(cfg)
    sim.chains["left"].loads.append(ExternalLoad("left", (8.0, 0.0, -8.0)))
    sim.chains["right"].loads.append(ExternalLoad("right", (-8.0, 0.0, -8.0)))
    for k in range(100):
        sim.step(k * cfg.period_s)
    left = [n.tension_n for n in sim.chains["left"].tendons.values()]
    right = [n.tension_n for n in sim.chains["right"].tendons.values()]
    assert max(left) > 40.5 and left == pytest.approx(right)
    # and the controller's lever model reads declared loads the same way
    q = np.zeros((1, 3))
    T = {g.name: 20.0 for g in cfg.groups}
    a = first_overload(cfg.chain("left"), q, T, np.ones(3, bool), DeclaredLoad("left", (8.0, 0.0, -8.0)), 1.0)
    b = first_overload(cfg.chain("right"), q, T, np.ones(3, bool), DeclaredLoad("right", (-8.0, 0.0, -8.0)), 1.0)
    assert a is not None and b is not None and (a.joint, a.moment_nmm) == pytest.approx((b.joint, b.moment_nmm))


def test_the_base_is_checked():
    d = yaml.safe_load(config_path("gripper.yaml").read_text())
    d["chains"][0]["base"]["colour"] = "red"
    with pytest.raises(ConfigError, match=r"chains\[0\].base: unknown key 'colour'"):
        parse_config(d, "g.yaml")
    d = yaml.safe_load(config_path("gripper.yaml").read_text())
    d["chains"][0]["base"]["rpy_deg"] = [0, 0, 400]
    with pytest.raises(ConfigError, match=r"chains\[0\].base.rpy_deg\[2\]: must be in \[-360, 360\], got 400"):
        parse_config(d, "g.yaml")
