import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from plc_ctrl.model.kinematics import (
    ChainGeometry, angle_distance_rad, chain_fk, chain_frames, joint_axes, rot_y, rot_z,
    snap_to_teeth, unit_transform, wrap_angle_rad,
)

B30 = math.radians(30.0)


def test_unit_transform_matches_paper_equations():
    q, L, b = 0.7, 30.0, B30
    R, p = unit_transform(q, L, b)
    cq, sq, cb, sb = math.cos(q), math.sin(q), math.cos(b), math.sin(b)
    R_paper = np.array([[cq * cb, -sq, cq * sb], [sq * cb, cq, sq * sb], [-sb, 0, cb]])
    p_paper = (L / b) * np.array([(1 - cb) * cq, (1 - cb) * sq, sb])
    np.testing.assert_allclose(R, R_paper, atol=1e-15)
    np.testing.assert_allclose(p, p_paper, rtol=1e-14)
    np.testing.assert_allclose(R, rot_z(q) @ rot_y(b), atol=1e-15)


def test_unit_transform_broadcasts_and_is_orthonormal():
    q = np.linspace(-4, 4, 12).reshape(3, 4)
    R, p = unit_transform(q, 30.0, B30)
    assert R.shape == (3, 4, 3, 3) and p.shape == (3, 4, 3)
    np.testing.assert_allclose(R @ np.swapaxes(R, -1, -2), np.broadcast_to(np.eye(3), R.shape), atol=1e-14)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-14)
    # chord length of an arc of length L and bend b is 2 (L/b) sin(b/2)
    np.testing.assert_allclose(np.linalg.norm(p, axis=-1), 2 * 30 / B30 * math.sin(B30 / 2), rtol=1e-14)


def test_straight_unit_beta_zero():
    R, p = unit_transform(1.1, 30.0, 0.0)
    np.testing.assert_allclose(p, [0, 0, 30.0], atol=1e-14)
    np.testing.assert_allclose(R, rot_z(1.1), atol=1e-15)
    # continuity as beta -> 0
    _, p_small = unit_transform(1.1, 30.0, 1e-9)
    np.testing.assert_allclose(p_small, p, atol=1e-7)


def test_chain_fk_batched_equals_one_at_a_time():
    rng = np.random.default_rng(1)
    L = np.array([30, 25, 30, 35, 30.0])
    b = np.radians([30, 20, 0, 30, 45.0])
    tool = np.array([1.0, -2.0, 7.0])
    Q = rng.uniform(-np.pi, np.pi, (50, 5))
    R, p = chain_fk(Q, L, b, tool)
    assert R.shape == (50, 3, 3) and p.shape == (50, 3)
    for m in range(0, 50, 7):
        T = np.eye(4)
        for j in range(5):
            Rj, pj = unit_transform(Q[m, j], L[j], b[j])
            A = np.eye(4)
            A[:3, :3], A[:3, 3] = Rj, pj
            T = T @ A
        R1, p1 = chain_fk(Q[m], L, b, tool)
        assert R1.shape == (3, 3) and p1.shape == (3,)
        np.testing.assert_allclose(R1, T[:3, :3], atol=1e-13)
        np.testing.assert_allclose(p1, T[:3, :3] @ tool + T[:3, 3], atol=1e-12)
        np.testing.assert_allclose(p[m], p1, atol=1e-12)
        np.testing.assert_allclose(R[m], R1, atol=1e-13)


def test_chain_fk_known_configurations():
    # all zero: units bend in the same plane -> a planar arc of 5 * 30 deg = 150 deg
    R, p = chain_fk(np.zeros(5), 30.0, B30)
    rho = 30 / B30
    total = 5 * B30
    np.testing.assert_allclose(p, [rho * (1 - math.cos(total)), 0, rho * math.sin(total)], atol=1e-12)
    np.testing.assert_allclose(R, rot_y(total), atol=1e-14)
    # two units, the second turned by pi: bends cancel, tip on a straight offset line
    R2, p2 = chain_fk([0.0, math.pi], 30.0, B30)
    np.testing.assert_allclose(R2[:, 2], [0, 0, 1], atol=1e-14)
    # straight chain is a line of length n L along z
    _, p3 = chain_fk(np.array([0.3, 2.0, -1.0]), 30.0, 0.0, tool_mm=[0, 0, 4])
    np.testing.assert_allclose(p3, [0, 0, 94.0], atol=1e-12)


def test_chain_fk_rejects_wrong_lengths():
    with pytest.raises(ValueError):
        chain_fk(np.zeros((3, 4)), [30.0, 30.0], B30)


@settings(max_examples=40, deadline=None)
@given(st.lists(st.floats(-10, 10), min_size=1, max_size=6), st.floats(-10, 10))
def test_base_symmetry(q, q1):
    """tip(q1 + a, ...) = RotZ(a) tip(q1, ...)."""
    q = np.array(q)
    _, p0 = chain_fk(q, 30.0, B30, [0, 1, 2])
    q2 = q.copy()
    q2[0] += q1
    _, p1 = chain_fk(q2, 30.0, B30, [0, 1, 2])
    np.testing.assert_allclose(p1, rot_z(q1) @ p0, atol=1e-10)


def test_chain_frames_and_axes():
    q = np.array([[0.2, 1.0, -0.4], [1.0, 2.0, 3.0]])
    Rf, pf = chain_frames(q, 30.0, B30)
    R, p = chain_fk(q, 30.0, B30)
    np.testing.assert_allclose(Rf[:, -1], R, atol=1e-14)
    np.testing.assert_allclose(pf[:, -1], p, atol=1e-12)
    v = joint_axes(q, 30.0, B30)
    assert v.shape == (2, 3, 3)
    np.testing.assert_allclose(v[:, 0], [[0, 0, 1]] * 2)
    # the second axis is the first unit's exit axis: tilted by beta from z
    np.testing.assert_allclose(v[:, 1, 2], math.cos(B30), atol=1e-14)


def test_wrap_aware_angles():
    assert angle_distance_rad(math.radians(324), 0.0) == pytest.approx(math.radians(36))
    assert angle_distance_rad(math.radians(72), 0.0) == pytest.approx(math.radians(72))
    assert angle_distance_rad(-math.pi, math.pi) == pytest.approx(0.0, abs=1e-12)
    assert wrap_angle_rad(3 * math.pi / 2) == pytest.approx(-math.pi / 2)
    np.testing.assert_array_equal(snap_to_teeth(np.radians([-1, 35, 359.0, 198]), 10), [0, 1, 0, 6])


def test_chain_geometry_validation_and_derived():
    g = ChainGeometry.paper_arm(5)
    assert g.n == 5 and g.teeth == 10
    assert g.joint_groups == ((0,), (1,), (2,), (3,), (4,))
    assert g.individually_controllable.all()
    assert g.bending_moment_mm4 == pytest.approx(math.pi * (8**4 - 2**4) / 32)
    assert g.area_mm2 == pytest.approx(math.pi * (64 - 4) / 4)
    with pytest.raises(ValueError):
        g.length_mm[0] = 3.0  # read-only
    with pytest.raises(ValueError):
        ChainGeometry(name="x", length_mm=[30, 30], beta_rad=[0.5])
    with pytest.raises(ValueError):
        ChainGeometry(name="x", length_mm=[30, 30], beta_rad=0.5, joint_groups=((0, 1), (1,)))
    p = ChainGeometry(name="pipe", length_mm=np.full(4, 30.0), beta_rad=B30,
                      joint_groups=((0, 1, 2), (3,)))
    np.testing.assert_array_equal(p.individually_controllable, [False, False, False, True])
    assert g.kinematic_key() == ChainGeometry.paper_arm(5).kinematic_key()
    assert g.kinematic_key() != ChainGeometry.paper_arm(5, tool_mm=[0, 0, 1]).kinematic_key()
