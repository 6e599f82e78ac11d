"""`plc plan` and the pictures: the plan's moves and configurations, the backbone geometry, the files."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from plc_ctrl.commands.cli import main
from plc_ctrl.config import load_config
from plc_ctrl.model.kinematics import chain_frames
from plc_ctrl.model.stiffness import joint_loosening_thresholds_n
from plc_ctrl.commands.pictures import (GIF_DPI, PICTURE_SIZE_IN, PNG_DPI, SAMPLES_PER_UNIT, backbone_mm,
                               ring_circles_mm)

ROOT = Path(__file__).resolve().parents[2]
ARM = str(ROOT / "config" / "five_unit_arm.yaml")
GRIPPER = str(ROOT / "config" / "gripper.yaml")
ARM_TASK = str(ROOT / "config" / "tasks" / "arm_reconfigure.yaml")
PNG_SIZE = (round(PICTURE_SIZE_IN[0] * PNG_DPI), round(PICTURE_SIZE_IN[1] * PNG_DPI))


def run(capsys, *argv) -> tuple[int, str, str]:
    rc = main(list(argv))
    out, err = capsys.readouterr()
    return rc, out, err


def plan_json(capsys, config, task) -> dict:
    rc, out, err = run(capsys, "plan", "--config", config, str(task), "--json")
    assert rc == 0, err
    return json.loads(out)


def test_plan_lists_the_dry_runs_moves_in_order_and_each_configuration_they_pass(capsys):
    plan = plan_json(capsys, ARM, ARM_TASK)
    step = plan["steps"][0]
    # the dry run's order (joint 4 the short way round: 288° is -72°)
    assert [(m["joint"], m["delta_teeth"]) for m in step["moves"]] == [(1, 1), (2, 2), (4, -2), (5, 4)]
    q = [0.0] * 5
    expected = [list(q)]
    for m in step["moves"]:
        assert m["from_deg"] == q[m["joint"] - 1]
        q[m["joint"] - 1] = (q[m["joint"] - 1] + 36.0 * m["delta_teeth"]) % 360.0
        assert m["to_deg"] == q[m["joint"] - 1]
        expected.append(list(q))
    assert [c["q_deg"]["arm"] for c in step["configurations"]] == expected[1:]
    assert [c["arm"] for c in plan["configurations"]] == expected
    assert expected[-1] == [36.0, 72.0, 0.0, 288.0, 144.0]
    assert plan["joint_moves"] == 4


def test_plan_thresholds_are_the_lever_models_at_the_tensions_in_effect(capsys):
    plan = plan_json(capsys, ARM, ARM_TASK)
    chain = load_config(ARM).chain("arm")
    last = plan["steps"][0]["configurations"][-1]
    q = np.radians(last["q_deg"]["arm"])
    tension = [g.locked_tension_n for g in chain.groups]
    assert plan["steps"][0]["tension_in_effect_n"] == {g.name: t for g, t in zip(chain.groups, tension)}
    want = joint_loosening_thresholds_n(chain.geometry(), q, np.array(tension))
    np.testing.assert_allclose(last["threshold_n"]["arm"], want, atol=1e-3)
    assert want[0] < want[-1]  # the base joint carries the longest lever


def test_a_declared_load_gives_the_magnitude_that_opens_each_joint(capsys, tmp_path):
    task = tmp_path / "hold.yaml"
    task.write_text("name: hold\nsteps:\n  - wait: {seconds: 2, load: {force_n: [0, 0, -3]}}\n")
    plan = plan_json(capsys, ARM, task)
    step = plan["steps"][0]
    assert step["configurations"] == [] and step["time_s"] == 2.0
    thr = np.array([math.inf if v is None else v for v in step["end"]["threshold_n"]["arm"]])
    weakest = int(np.argmin(thr))
    # the threshold is where the dry run's check (safety factor 1.5) turns: just below it holds,
    # just above it is refused at that joint
    safety = load_config(ARM).safety.overload_safety_factor
    for scale, ok in ((0.99, True), (1.01, False)):
        fz = float(thr[weakest] / safety * scale)
        task.write_text(f"name: hold\nsteps:\n  - wait: {{seconds: 2, load: {{force_n: [0, 0, {-fz!r}]}}}}\n")
        rc, _, err = run(capsys, "plan", "--config", ARM, str(task))
        assert (rc == 0) == ok, err
        if not ok:
            assert f"would open joint {weakest + 1} " in err


def test_two_chains_move_together_and_the_step_takes_the_longer_chains_time(capsys, tmp_path):
    task = tmp_path / "both.yaml"
    task.write_text("name: both\nsteps:\n  - reconfigure: {chains: {left: [36, 0, 0], right: [36, 36, 0]}}\n")
    step = plan_json(capsys, GRIPPER, task)["steps"][0]
    assert [(m["chain"], m["joint"]) for m in step["moves"]] == [("left", 1), ("right", 1), ("right", 2)]
    assert [c["q_deg"] for c in step["configurations"]] == [
        {"left": [36.0, 0.0, 0.0], "right": [36.0, 0.0, 0.0]},  # move 1 of both chains at once
        {"left": [36.0, 0.0, 0.0], "right": [36.0, 36.0, 0.0]}]
    right = sum(m["time_s"] for m in step["moves"] if m["chain"] == "right")
    assert step["time_s"] == pytest.approx(right, abs=2e-3)
    assert step["time_s"] < sum(m["time_s"] for m in step["moves"])


def test_plan_text_names_every_move_and_the_tensions(capsys):
    rc, out, _ = run(capsys, "plan", "--config", ARM, ARM_TASK)
    assert rc == 0
    assert "4 joint moves" in out and "arm joint 4 -2 teeth" in out
    assert "tensions: 40 N in every group" in out
    assert "→ arm [36 72 0 288 144] deg" in out


def test_the_backbone_points_are_the_forward_kinematics():
    cfg = load_config(GRIPPER)
    right = cfg.chain("right").geometry()  # based at x = +80, turned 180° about z
    q = np.radians([[0, 0, 0], [36, 72, 108], [324, 180, 36]])
    b = backbone_mm(right, q)
    Rc, pc = chain_frames(q, right.length_mm, right.beta_rad)
    s = SAMPLES_PER_UNIT
    np.testing.assert_allclose(b.centre_mm[:, ::s], right.to_robot_mm(pc), atol=1e-9)
    np.testing.assert_allclose(b.frames_p_mm, right.to_robot_mm(pc), atol=1e-9)
    for k in range(len(q)):
        R_tip, p_tip = right.robot_fk(q[k])
        np.testing.assert_allclose(b.tip_mm[k], p_tip, atol=1e-9)
        np.testing.assert_allclose(b.frames_R[k, -1], R_tip, atol=1e-9)
    # every sample on its unit's arc: equal chords 2 (L/beta) sin(beta / 2s)
    L, beta = right.length_mm[0], right.beta_rad[0]
    chords = np.linalg.norm(np.diff(b.centre_mm, axis=1), axis=-1)
    np.testing.assert_allclose(chords, 2 * (L / beta) * math.sin(beta / (2 * s)), rtol=1e-12)
    assert b.centre_mm[0, 0, 0] == pytest.approx(80.0)


def test_rings_are_circles_about_each_joint_axis():
    arm = load_config(ARM).chain("arm").geometry()
    b = backbone_mm(arm, np.radians([36, 72, 0, 288, 144]))
    rings = ring_circles_mm(b, 11.0)
    assert rings.shape == (1, 5, 25, 3)
    rel = rings - b.frames_p_mm[:, :-1, None, :]
    np.testing.assert_allclose(np.linalg.norm(rel, axis=-1), 11.0, rtol=1e-12)
    axis = b.frames_R[:, :-1, :, 2]
    np.testing.assert_allclose(np.einsum("mnkc,mnc->mnk", rel, axis), 0.0, atol=1e-9)


@pytest.mark.slow
def test_the_gif_has_one_frame_per_configuration(capsys, tmp_path):
    from PIL import Image

    gif = tmp_path / "arm.gif"
    rc, out, err = run(capsys, "plan", "--config", ARM, ARM_TASK, "--json", "--plot", str(gif))
    assert rc == 0, err
    plan = json.loads(out)
    with Image.open(gif) as im:
        assert im.format == "GIF"
        assert im.n_frames == len(plan["configurations"]) == 5
        assert im.size == (round(PICTURE_SIZE_IN[0] * GIF_DPI), round(PICTURE_SIZE_IN[1] * GIF_DPI))


@pytest.mark.slow
def test_plan_and_fk_pngs_are_images_of_the_stated_size(capsys, tmp_path):
    from PIL import Image

    plan_png, fk_png = tmp_path / "plan.png", tmp_path / "fk.png"
    assert run(capsys, "plan", "--config", ARM, ARM_TASK, "--plot", str(plan_png))[0] == 0
    rc, out, err = run(capsys, "fk", "--config", GRIPPER, "--chain", "left", "--q-deg", "36", "0", "0",
                       "--plot", str(fk_png), "--json")
    assert rc == 0, err
    assert json.loads(out)["plot"] == str(fk_png)
    for p in (plan_png, fk_png):
        with Image.open(p) as im:
            im.verify()
        with Image.open(p) as im:
            assert (im.format, im.size) == ("PNG", PNG_SIZE)


def one_line_error(capsys, argv) -> str:
    rc, out, err = run(capsys, *argv)
    assert rc == 2 and out == ""
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    return err.strip()


def test_bad_input_gets_one_line_and_exit_2(capsys, tmp_path):
    missing = tmp_path / "none.yaml"
    assert one_line_error(capsys, ["plan", "--config", ARM, str(missing)]) == (
        f"plc plan: {missing}: cannot read: No such file or directory")
    heavy = tmp_path / "heavy.yaml"
    heavy.write_text("name: heavy\nsteps:\n  - wait: {seconds: 1, load: {force_n: [0, 0, -500]}}\n")
    err = one_line_error(capsys, ["plan", "--config", ARM, str(heavy)])
    assert err.startswith(f"plc plan: {heavy}: steps[0].wait: chain 'arm': the declared load would open joint 1")
    assert one_line_error(capsys, ["plan", "--config", ARM, ARM_TASK, "--plot", str(tmp_path / "x.svg")]) == (
        f"plc plan: --plot {tmp_path / 'x.svg'}: unsupported picture type '.svg' (use .gif or .png)")
    nowhere = tmp_path / "no" / "x.gif"
    assert one_line_error(capsys, ["plan", "--config", ARM, ARM_TASK, "--plot", str(nowhere)]) == (
        f"plc plan: --plot {nowhere}: no such directory '{nowhere.parent}'")
    assert one_line_error(capsys, ["fk", "--config", ARM, "--q-deg", "0", "0", "0", "0", "0", "--plot",
                                   str(tmp_path / "x.gif")]) == (
        f"plc fk: --plot {tmp_path / 'x.gif'}: unsupported picture type '.gif' (use .png)")
    assert not list(tmp_path.glob("*.gif")) and not list(tmp_path.glob("*.svg"))
