"""The paper's runs of the five-unit arm (fig. point_reach D, E) as shipped task files, run on the
simulator with the invariants checked every tick: each joint through its ten teeth (the tool tip
on a circle about that joint's axis), and a C-shape and an S-shape from a seeded random start."""

from __future__ import annotations

import re

import numpy as np
import pytest

from plc_ctrl.commands import cli
from plc_ctrl.config import load_config
from plc_ctrl.control.goals import Reconfigure, RotateJoint
from plc_ctrl.model.kinematics import chain_frames
from plc_ctrl.control.tasks import load_task

from tests.conftest import CONFIG_DIR, assert_angles_equal, config_path, lockstep

ARM = config_path("five_unit_arm.yaml")
TASKS = CONFIG_DIR / "tasks"
JOINTS = (1, 2, 3, 4, 5)
CIRCLE_TASKS = [f"arm_joint{j}_circle.yaml" for j in JOINTS]
SHAPE_TASKS = ["arm_c_shape.yaml", "arm_s_shape.yaml"]
TOOTH_DEG = 36.0


@pytest.fixture(scope="module")
def cfg():
    return load_config(ARM)


class _Collect:
    def __init__(self):
        self.events: list[dict] = []

    def emit(self, e: dict) -> None:
        self.events.append(e)


def run_task(cfg, name: str):
    """Run a shipped task in lockstep; the result, the estimate (deg) after each goal, the checker."""
    task = load_task(TASKS / name, cfg)
    log = _Collect()
    result, _, checker = lockstep(cfg, task.goals, log=log)
    assert result["state"] == "STOPPED" and result["fault"] is None, result["fault"]
    assert result["goals_done"] == len(task.goals) and result["goals_failed"] == 0
    done = [e["q_deg"]["arm"] for e in log.events if e["event"] == "goal_done"]
    assert len(done) == len(task.goals)
    return task, result, np.array(done), checker


def assert_estimate_is_the_truth(result, checker):
    assert_angles_equal(result["q_deg_estimated"], result["q_deg_true"])
    assert result["uncertain_joints"] == [] and result["all_locked"]
    assert checker.known_checks > 0 and checker.shaft_moves > 0  # the per-tick checks ran


def robot_frames(geometry, q_deg):
    """Unit frames of configurations (M, n) in the robot frame: R (M, n+1, 3, 3), p (M, n+1, 3)."""
    R, p = chain_frames(np.radians(q_deg), geometry.length_mm, geometry.beta_rad)
    return geometry.base_rotation @ R, geometry.to_robot_mm(p)


def fit_circle(points):
    """Least-squares circle through 3-D points: centre, unit normal of its plane, radius, and the
    largest distance of a point from the plane and from the circle."""
    mean = points.mean(axis=0)
    _, _, vt = np.linalg.svd(points - mean)
    u, v, normal = vt
    xy = np.stack([(points - mean) @ u, (points - mean) @ v], axis=-1)
    # x^2 + y^2 = 2 a x + 2 b y + c: linear in (a, b, c); the centre is (a, b), r^2 = c + a^2 + b^2
    A = np.column_stack([2.0 * xy, np.ones(len(xy))])
    (a, b, c), *_ = np.linalg.lstsq(A, (xy**2).sum(axis=1), rcond=None)
    centre = mean + a * u + b * v
    radius = float(np.sqrt(c + a * a + b * b))
    off_plane = float(np.abs((points - centre) @ normal).max())
    off_circle = float(np.abs(np.linalg.norm(points - centre, axis=1) - radius).max())
    return centre, normal, radius, off_plane, off_circle


def signed_turns_deg(points, centre, axis):
    """The angle (deg, right-handed about ``axis``) from each point to the next, seen from the centre."""
    a, b = points[:-1] - centre, points[1:] - centre
    return np.degrees(np.arctan2(np.cross(a, b) @ axis, np.sum(a * b, axis=1)))


def bend_axes(geometry, q_deg):
    """The axis (robot frame) each unit bends its beta about: the y axis of its exit frame, since a
    unit's exit frame is RotZ(q) RotY(beta) on its base frame. (n, 3)."""
    R, _ = robot_frames(geometry, np.atleast_2d(q_deg))
    return R[0, 1:, :, 1]


@pytest.mark.parametrize("name", CIRCLE_TASKS + SHAPE_TASKS)
def test_the_dry_run_accepts_the_task(name, capsys):
    path = str(TASKS / name)
    assert cli.main(["check-task", "--config", str(ARM), path]) == 0
    assert capsys.readouterr().out.startswith(f"{path}: ok: ")


@pytest.mark.slow
@pytest.mark.parametrize("joint", JOINTS)
def test_one_joint_through_ten_teeth_draws_a_circle_about_its_axis(cfg, joint):
    task, result, done, checker = run_task(cfg, f"arm_joint{joint}_circle.yaml")
    first, *teeth = task.goals
    assert isinstance(first, Reconfigure) and len(teeth) == 10
    assert all(isinstance(g, RotateJoint) and g.joint == joint and np.isclose(np.degrees(g.delta_rad), TOOTH_DEG)
               for g in teeth)
    start = np.degrees(first.q_rad)
    assert_angles_equal(done[0], start)

    # one tooth per step on joint j, every other joint held, back at the start after ten
    after = done[1:]
    want = np.tile(start, (10, 1))
    want[:, joint - 1] = start[joint - 1] + TOOTH_DEG * np.arange(1, 11)
    for got, w in zip(after, want):
        assert_angles_equal(got, w)

    geometry = cfg.chain("arm").geometry()
    _, tips = geometry.robot_fk(np.radians(after))
    _, start_tip = geometry.robot_fk(np.radians(start))
    R0, p0 = robot_frames(geometry, start[None])
    axis, on_axis = R0[0, joint - 1, :, 2], p0[0, joint - 1]  # joint j turns about unit j-1's exit z

    centre, normal, radius, off_plane, off_circle = fit_circle(tips)
    assert off_plane < 1e-6 and off_circle < 1e-6
    assert np.linalg.norm(np.cross(normal, axis)) < 1e-9  # the circle's axis is joint j's axis …
    from_axis = centre - on_axis
    assert np.linalg.norm(from_axis - (from_axis @ axis) * axis) < 1e-6  # … through its centre
    d = start_tip - on_axis
    assert radius == pytest.approx(np.linalg.norm(d - (d @ axis) * axis), abs=1e-6)
    assert radius > 5.0  # a circle, not a point on the axis

    # ten distinct points a tooth apart, turning the positive way about the joint axis
    assert np.allclose(signed_turns_deg(np.vstack([start_tip, tips]), centre, axis), TOOTH_DEG, atol=1e-6)
    gaps = np.linalg.norm(tips[:, None] - tips[None], axis=-1)[np.triu_indices(10, 1)]
    assert gaps.min() == pytest.approx(2.0 * radius * np.sin(np.radians(TOOTH_DEG / 2)), rel=1e-6)
    assert np.allclose(tips[-1], start_tip, atol=1e-9)
    assert result["tip_mm"] == pytest.approx(start_tip.tolist(), abs=1e-3)
    assert_estimate_is_the_truth(result, checker)


def random_start_deg(name: str) -> np.ndarray:
    """The start configuration the task file's header says it drew: default_rng(seed) teeth × 36°."""
    header = (TASKS / name).read_text()
    seed = int(re.search(r"default_rng\((\d+)\)\.integers\(0, 10, size=5\) \* 36", header).group(1))
    return np.random.default_rng(seed).integers(0, 10, size=5) * TOOTH_DEG


@pytest.mark.slow
@pytest.mark.parametrize("name, reversals", [("arm_c_shape.yaml", 0), ("arm_s_shape.yaml", 1)])
def test_a_c_or_an_s_from_a_random_start(cfg, name, reversals):
    task, result, done, checker = run_task(cfg, name)
    geometry = cfg.chain("arm").geometry()
    start = random_start_deg(name)
    assert_angles_equal(np.degrees(task.goals[0].q_rad), start)  # the header's draw is the first step
    assert_angles_equal(done[0], start)
    target = np.degrees(task.goals[-1].q_rad)
    assert_angles_equal(done[-1], target)
    assert_angles_equal(result["q_deg_true"], target)
    assert sorted(result["goals"][-1]["joints_moved"]) == [1, 2, 3, 4, 5]  # no joint started on its shape

    start_axes = bend_axes(geometry, start)
    assert not np.allclose(np.abs(start_axes @ start_axes[0]), 1.0)  # the random start is not planar

    # the shape: every unit bends in one plane (all bend axes parallel, the backbone in the plane
    # they are normal to), and its bend direction reverses never (C) or once (S) along the chain
    axes = bend_axes(geometry, target)
    along = axes @ axes[0]
    assert np.allclose(np.abs(along), 1.0, atol=1e-9)
    _, backbone = robot_frames(geometry, target[None])
    assert np.abs((backbone[0] - backbone[0, 0]) @ axes[0]).max() < 1e-9
    signs = np.sign(along)
    assert np.count_nonzero(np.diff(signs)) == reversals, signs
    # total turning of the backbone's tangent: the C curls all 150°, the S 60° one way then 90° back
    bends = signs * np.degrees(geometry.beta_rad)
    assert abs(bends.sum()) == pytest.approx(150.0 if reversals == 0 else 30.0)
    assert_estimate_is_the_truth(result, checker)
