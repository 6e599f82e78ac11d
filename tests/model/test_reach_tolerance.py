"""`plc ik`'s "reachable": one rule for the default tolerance and its source, whatever the method
(auto, kdtree, mitm) and whether a --cache holds the workspace (plc_ctrl.model.ik.reach_tolerance).

Before: the README's own example said reachable (5 mm, "default") without a cache and not
reachable (4.744 mm, "workspace resolution") with one; on the pipe robot kdtree said 4.744 mm and
mitm 5 mm for the same target."""

from __future__ import annotations

import json

import numpy as np
import pytest

from plc_ctrl.commands import cli
from plc_ctrl.config import load_config
from plc_ctrl.model import ik as ik_model
from plc_ctrl.model.ik import joint_angle_sets
from plc_ctrl.model.workspace import build_workspace, load_or_build_workspace
from tests.conftest import CONFIG_DIR

ARM = str(CONFIG_DIR / "five_unit_arm.yaml")
PIPE = str(CONFIG_DIR / "pipe_robot.yaml")
PIPE_REF = ["0", "180"] * 8  # its initial angles: straight
PIPE_RESOLUTION_MM = 4.744139479  # joints 14-16: 1000 configurations
PIPE_TARGET = ["57", "25", "447"]  # 4.834 mm from the nearest tip: between the resolution and 5 mm


def ik(capsys, *argv):
    capsys.readouterr()
    rc = cli.main(["ik", *argv, "--json"])
    out, err = capsys.readouterr()
    assert rc == 0, err
    return json.loads(out), err


@pytest.mark.slow  # builds the arm's 10^5-configuration workspace a few times
def test_the_readme_example_has_one_verdict_by_every_method_and_with_a_cache(capsys, tmp_path):
    cache = str(tmp_path / "ws.npz")
    base = ["--config", ARM, "--target-mm", "40", "20", "110"]
    answers = {
        "auto": ik(capsys, *base),
        "kdtree": ik(capsys, *base, "--method", "kdtree"),
        "mitm": ik(capsys, *base, "--method", "mitm"),
        "cache built": ik(capsys, *base, "--cache", cache),
        "cache read": ik(capsys, *base, "--cache", cache),  # the file holds the resolution, 4.744 mm
        "cache read, kdtree": ik(capsys, *base, "--cache", cache, "--method", "kdtree"),
    }
    for how, (d, err) in answers.items():
        assert (d["reach_tolerance_mm"], d["reach_tolerance_from"], d["reachable"]) == (5.0, "default", True), how
        assert d["error_mm"] == pytest.approx(4.952196319, abs=1e-8), how
        assert err == "", how


def test_a_pipe_robot_target_has_one_verdict_by_every_method_and_with_a_cache(capsys, tmp_path):
    cache = str(tmp_path / "pipe_ws.npz")
    base = ["--config", PIPE, "--target-mm", *PIPE_TARGET, "--reference-deg", *PIPE_REF]
    warning = ("plc ik: warning: target (57, 25, 447) is out of reach: the nearest tip is 4.834 mm away (more "
               "than the 4.744 mm workspace resolution); answering with the nearest configuration\n")
    for how in (["--method", "kdtree"], ["--method", "mitm"], ["--method", "auto"], ["--cache", cache],
                ["--cache", cache], ["--cache", cache, "--method", "mitm"]):
        d, err = ik(capsys, *base, *how)
        assert d["reach_tolerance_from"] == "workspace resolution", how
        assert d["reach_tolerance_mm"] == pytest.approx(PIPE_RESOLUTION_MM, abs=1e-9), how
        assert d["reachable"] is False and d["error_mm"] == pytest.approx(4.834491669, abs=1e-8), how
        assert err == warning, how


@pytest.mark.slow  # builds and caches the arm's workspace
def test_the_rule_is_the_chain_size_not_what_is_at_hand(tmp_path):
    reach_tolerance = ik_model.reach_tolerance
    DEFAULT_REACH_TOLERANCE_MM, RESOLUTION_CONFIGURATIONS = 5.0, ik_model.RESOLUTION_CONFIGURATIONS
    assert ik_model.DEFAULT_REACH_TOLERANCE_MM == DEFAULT_REACH_TOLERANCE_MM
    arm = load_config(ARM).chain(None).geometry()
    pipe_chain = load_config(PIPE).chain(None)
    pipe, ref = pipe_chain.geometry(), np.array(pipe_chain.initial_q_rad)
    assert reach_tolerance(arm) == (DEFAULT_REACH_TOLERANCE_MM, "default")
    # a cached workspace knows the arm's resolution; the rule still says 5 mm
    ws, _ = load_or_build_workspace(arm, tmp_path / "arm.npz")
    cached, loaded = load_or_build_workspace(arm, tmp_path / "arm.npz")
    assert loaded and cached.known_resolution_mm == pytest.approx(4.7441394794, abs=1e-9)
    assert reach_tolerance(arm, None, cached) == (DEFAULT_REACH_TOLERANCE_MM, "default")
    # the pipe robot's joints 14-16: with or without its workspace, the same resolution
    sets = joint_angle_sets(pipe, ref)
    assert np.prod([len(s) for s in sets]) == 1000 <= RESOLUTION_CONFIGURATIONS
    alone = reach_tolerance(pipe, ref)
    given = reach_tolerance(pipe, ref, build_workspace(pipe, angle_sets=sets))
    assert alone == given and alone[1] == "workspace resolution"
    assert alone[0] == pytest.approx(PIPE_RESOLUTION_MM, abs=1e-9)
    # a workspace over other angle sets (another reference) is not used for this one
    other = build_workspace(pipe, angle_sets=joint_angle_sets(pipe, np.zeros(pipe.n)))
    assert reach_tolerance(pipe, ref, other) == alone
