import math

import numpy as np
import pytest

from plc_ctrl.model import stiffness as st
from plc_ctrl.model import torsion as tor
from plc_ctrl.model.data import comparison_table_resource
from plc_ctrl.model.kinematics import ChainGeometry, joint_axes, rot_z


def unit():
    return ChainGeometry.paper_arm(1, name="bench")


# ----------------------------------------------------------------- firmed
def test_single_unit_firmed_stiffness_is_15_n_per_mm():
    g = unit()
    k = st.single_unit_firmed_stiffness_n_per_mm(g)  # polar J, E = 100 MPa, h = 20 mm
    assert k == pytest.approx(15.0, abs=0.1)  # measured ~15 N/mm
    # E range of Table I scales it linearly
    k130 = st.single_unit_firmed_stiffness_n_per_mm(g, youngs_modulus_mpa=130.0)
    assert k130 == pytest.approx(19.53, abs=0.01)
    # the textbook area moment would predict half of it
    ka = st.single_unit_firmed_stiffness_n_per_mm(g.replace(second_moment="area"))
    assert ka == pytest.approx(k / 2)
    assert k == pytest.approx(3 * 100 * math.pi * (8**4 - 2**4) / 32 / 20**3)


def test_eq12_compliance_structure():
    g = ChainGeometry.paper_arm(5)
    rng = np.random.default_rng(2)
    q = rng.choice(np.radians(np.arange(0, 360, 36)), (20, 5))
    C = st.firmed_compliance_q(g, q)
    assert C.shape == (20, 3, 3)
    np.testing.assert_allclose(C, np.swapaxes(C, 1, 2), atol=1e-15)
    assert np.all(np.linalg.eigvalsh(C) > 0)
    # vectorised == one at a time, and explicit formula
    v = joint_axes(q[3], g.length_mm, g.beta_rad)
    E, I, A, L = g.youngs_modulus_mpa, g.bending_moment_mm4, g.area_mm2, 30.0
    C_ref = sum(L * np.outer(vi, vi) / (E * A) + L**3 / (3 * E * I) * (np.eye(3) - np.outer(vi, vi)) for vi in v)
    np.testing.assert_allclose(C[3], C_ref, rtol=1e-13)
    np.testing.assert_allclose(st.firmed_compliance_q(g, q[3]), C_ref, rtol=1e-13)
    # trace is configuration independent (sum of per-unit traces)
    np.testing.assert_allclose(np.trace(C, axis1=1, axis2=2), np.trace(C_ref))
    # base rotation rotates the compliance: C(q1 + a) = Rz C Rz^T
    q2 = q[3].copy()
    q2[0] += math.radians(36)
    Rz = rot_z(math.radians(36))
    np.testing.assert_allclose(st.firmed_compliance_q(g, q2), Rz @ C_ref @ Rz.T, atol=1e-12)


def test_beam_model_reduces_to_cantilever_and_is_softer_for_chains():
    straight = ChainGeometry(name="s", length_mm=[20.0], beta_rad=[0.0])
    np.testing.assert_allclose(st.firmed_compliance_q(straight, [0.0], "beam"),
                               st.firmed_compliance_q(straight, [0.0]), rtol=1e-12)
    # two straight units of 15 mm = one cantilever of 30 mm: L^3/(3EI)
    two = ChainGeometry(name="s2", length_mm=[15.0, 15.0], beta_rad=[0.0, 0.0])
    C = st.firmed_compliance_q(two, [0.0, 0.0], "beam")
    assert C[0, 0] == pytest.approx(30.0**3 / (3 * two.youngs_modulus_mpa * two.bending_moment_mm4))
    # for the five-unit arm the lever arms make it far softer than eq. 12
    g = ChainGeometry.paper_arm(5)
    q = np.radians([0, 36, 180, 72, 0.0])
    kb = 1 / np.diag(st.firmed_compliance_q(g, q, "beam"))
    kp = 1 / np.diag(st.firmed_compliance_q(g, q))
    assert np.all(kb < kp)


def test_directional_and_anisotropy():
    g = ChainGeometry.paper_arm(5)
    C = st.firmed_compliance_q(g, np.zeros(5))
    kx = st.directional_stiffness_n_per_mm(C, [2.0, 0, 0])
    assert kx == pytest.approx(1 / C[0, 0])
    np.testing.assert_allclose(st.stiffness_xyz_n_per_mm(C), 1 / np.diag(C))
    u, disp, secant, directional = st.anisotropy_sphere(C, force_n=50.0)
    assert disp.shape == (len(u), 3)
    # k(u) bounded by the eigen-stiffnesses; secant stiffness |F|/|d| >= 1/(u^T C u) ... no:
    lam = np.linalg.eigvalsh(C)
    assert directional.min() >= 1 / lam.max() - 1e-9 and directional.max() <= 1 / lam.min() + 1e-9
    assert np.all(secant <= directional + 1e-9)  # |Cu| >= u^T C u for unit u
    assert directional.max() / directional.min() > 1.5  # anisotropic


@pytest.mark.slow
def test_anisotropy_over_all_configurations(ws5):
    g = ChainGeometry.paper_arm(5)
    C = st.firmed_compliance_q(g, ws5.all_q_rad())
    k = st.stiffness_xyz_n_per_mm(C)
    assert k.shape == (10**5, 3)
    # the paper model: every unit's axial term is stiff, so z is the stiffest direction at q=0
    assert np.all(k > 0) and np.isfinite(k).all()
    assert k[:, 0].max() / k[:, 0].min() > 1.2


# ----------------------------------------------------------------- threshold
@pytest.mark.parametrize("T,lo,hi", [(30, 14, 19), (40, 24, 26), (50, 28, 33)])
def test_thresholds_in_measured_intervals(T, lo, hi):
    f = float(st.loosening_threshold_n(T))  # defaults: paper unit, load 20 mm above, horizontal
    assert f == pytest.approx(0.6 * T)
    assert lo - 1e-9 <= f <= hi + 1e-9


def test_threshold_vector_form_matches_paper_torques():
    T, F_dir, h, r = 40.0, np.array([1.0, 0, 0]), 20.0, 6.0
    F_th = float(st.loosening_threshold_n(T, (0, 0, h), F_dir, r))
    # the paper's fulcrum on the ring edge along F, load right above the fulcrum
    p_fu = r * F_dir
    tau_ext, tau_res = st.lever_torques_nmm(p_fu + [0, 0, h], p_fu, F_th * F_dir, [0, 0, -T])
    assert np.linalg.norm(tau_ext) == pytest.approx(np.linalg.norm(tau_res))
    np.testing.assert_allclose(tau_ext, -tau_res, atol=1e-9)
    # a force pulling the unit off (upwards tilt) opens sooner; pressing down holds longer
    up = float(st.loosening_threshold_n(T, (0, 0, h), [1, 0, 0.3], r))
    down = float(st.loosening_threshold_n(T, (0, 0, h), [1, 0, -0.3], r))
    assert up < F_th < down
    # worst direction: sqrt(h^2 + r^2) lever
    assert float(st.loosening_threshold_n(T, (0, 0, h), None, r)) == pytest.approx(2 * r * T / math.hypot(h, r))
    # pure compression never opens
    assert np.isinf(st.loosening_threshold_n(T, (0, 0, h), [0, 0, -1], r))


def test_worst_direction_is_the_min_over_sampled_directions():
    rng = np.random.default_rng(0)
    for _ in range(5):
        l = rng.normal(0, 20, 3)
        u = st.sphere_directions(60, 120)
        f = st.loosening_threshold_n(30.0, l, u, 6.0)
        assert float(st.loosening_threshold_n(30.0, l, None, 6.0)) == pytest.approx(f.min(), rel=2e-3)
        assert float(st.loosening_threshold_n(30.0, l, None, 6.0)) <= f.min() + 1e-9


def test_chain_thresholds_per_joint():
    g = ChainGeometry.paper_arm(5)
    q = np.radians([0, 180, 0, 180, 0.0])  # a zig-zag, nearly straight column
    f = st.joint_loosening_thresholds_n(g, q, 40.0)
    assert f.shape == (5,)
    # the proximal joint has the longest lever: lowest threshold
    assert np.argmin(f) == 0
    assert np.all(np.diff(f) > 0)
    # one-unit chain with its tip 20 mm up reproduces 0.6 T for a horizontal push
    s = ChainGeometry(name="s", length_mm=[20.0], beta_rad=[0.0])
    assert float(st.joint_loosening_thresholds_n(s, [0.0], 40.0, direction=[0, 1, 0])[0]) == pytest.approx(24.0)
    # vectorised over configurations
    F = st.joint_loosening_thresholds_n(g, np.stack([q, np.zeros(5)]), [30, 40, 50, 60, 70.0])
    assert F.shape == (2, 5)
    np.testing.assert_allclose(F[0], st.joint_loosening_thresholds_n(g, q, [30, 40, 50, 60, 70.0]))


def test_required_tension_inverts_threshold():
    T = st.required_tension_n(24.0, safety_factor=1.0)
    assert float(T) == pytest.approx(40.0)
    assert float(st.required_tension_n(24.0, safety_factor=1.5)) == pytest.approx(60.0)
    g = ChainGeometry.paper_arm(5, joint_groups=((0, 1, 2), (3,), (4,)))
    q = np.radians([0, 36, 72, 0, 180.0])
    Tj = st.required_joint_tensions_n(g, q, 10.0, direction=[1, 0, 0], safety_factor=2.0)
    fth = st.joint_loosening_thresholds_n(g, q, Tj / 2.0, direction=[1, 0, 0])
    np.testing.assert_allclose(fth, 10.0)
    Tg = st.required_group_tensions_n(g, q, 10.0, direction=[1, 0, 0], safety_factor=2.0)
    np.testing.assert_allclose(Tg, [Tj[:3].max(), Tj[3], Tj[4]])
    # a force vector is accepted directly
    np.testing.assert_allclose(st.required_joint_tensions_n(g, q, [10.0, 0, 0], safety_factor=2.0), Tj)


# ----------------------------------------------------------------- loosening
def test_force_deflection_curve_shape():
    g = unit()
    d = np.linspace(0, 8, 161)
    curves = {T: st.force_deflection_n(d, T, g) for T in (0, 30, 40, 50)}
    k_f = st.single_unit_firmed_stiffness_n_per_mm(g)
    for T in (30, 40, 50):
        F = curves[T]
        small = d < 0.6 * T / k_f
        np.testing.assert_allclose(F[small], k_f * d[small])  # follows the firmed line
        slope_after = np.diff(F)[-10:] / np.diff(d)[-10:]
        assert slope_after.mean() < 0.5 * k_f
    # parallel after separation: same loosening slope for all T > 0
    s = [np.diff(curves[T])[-1] / np.diff(d)[-1] for T in (30, 40, 50)]
    np.testing.assert_allclose(s, s[0])
    # higher tension -> higher curve; T = 0 is very flat (shaft and skin only)
    assert np.all(curves[50][-1] > curves[40][-1] > curves[30][-1] > curves[0][-1])
    assert curves[0][-1] / 8.0 < 1.0
    # inverse
    F = np.array([5.0, 20.0, 35.0])
    np.testing.assert_allclose(st.force_deflection_n(st.deflection_mm(F, 40, g), 40, g), F)


def test_loosening_stiffness_independent_of_tension():
    g = unit()
    k = [st.loosening_rotational_stiffness_nmm_per_rad(g, T) for T in (10, 30, 60)]
    np.testing.assert_allclose(k, k[0])
    assert float(st.loosening_rotational_stiffness_nmm_per_rad(g, 0)) == pytest.approx(
        g.loose_joint_stiffness_nmm_per_rad)
    # default shaft/skin stiffness is the paper's 0.85 N/mm minimum at the 20 mm push point
    assert g.loose_joint_stiffness_nmm_per_rad / 20.0**2 == pytest.approx(0.85)


# ----------------------------------------------------------------- torsion
def test_spine_twist_formula():
    G = 40.0
    tw = tor.spine_twist_rad(1000.0, 30.0, 8.0, 2.0, G)
    assert tw == pytest.approx(2 * 30 * 1000 / (math.pi * (4**4 - 1**4) * G))
    J = tor.ring_polar_moment_mm4(4.0, 1.0)
    assert tw == pytest.approx(1000 * 30 / (J * G))


def test_skin_twist_independent_of_convolutions():
    d = np.linspace(15.0, 20.0, 6)
    tw = np.array([tor.skin_twist_rad(1000.0, 30.0, 22.0, d, 0.2, 1000.0, N) for N in (1, 2, 4, 6, 8)])
    np.testing.assert_allclose(tw, np.broadcast_to(tw[0], tw.shape), rtol=1e-12)
    # but it does depend on the diameters, and a thicker wall twists less
    assert np.all(np.diff(tw[0]) < 0)  # a larger inner diameter stiffens the skin
    assert tor.skin_twist_rad(1000, 30, 22, 17, 0.4, 1000, 4) < tor.skin_twist_rad(1000, 30, 22, 17, 0.2, 1000, 4)
    # a cylinder (D = d) reduces to the thin tube formula
    cyl = tor.skin_twist_rad(1000.0, 30.0, 20.0, 20.0, 0.2, 1000.0, 3)
    assert cyl == pytest.approx(1000 * 30 / (tor.skin_polar_moment_mm4(20.0, 0.2) * 1000.0))
    # skin is much stiffer in torsion than the resin spine (defaults)
    g = unit()
    sp = tor.spine_twist_rad(1000.0, 30.0, 8, 2, g.shear_modulus_mpa)
    sk = tor.skin_twist_rad(1000.0, 30.0, 22, 17, g.skin_thickness_mm, g.skin_shear_modulus_mpa, 4)
    assert sk < sp / 10


# ----------------------------------------------------------------- normalised
def test_normalized_stiffness_and_ratio_9_5():
    tab = st.parse_comparison_csv(comparison_table_resource().read_text())
    ours = np.flatnonzero(tab["ours"])[0]
    kmax, kmin = tab["max_n_per_mm"][ours], tab["min_n_per_mm"][ours]
    assert kmax / kmin == pytest.approx(9.5, abs=0.05)  # 8.07 / 0.85 = 9.49
    assert round(kmax / kmin, 1) == tab["ratio"][ours] == 9.5
    # L = 20 mm and R = 4 mm reproduce the paper's normalised values
    assert float(st.normalized_stiffness(8.07, 20.0, 4.0)) == pytest.approx(252.19, abs=0.01)
    assert float(st.normalized_stiffness(0.85, 20.0, 4.0)) == pytest.approx(26.56, abs=0.01)
    # ours has the largest ratio in the table
    assert tab["ratio"][ours] == np.nanmax(tab["ratio"])
    # the listed ratios are consistent with the originals (to the table's rounding)
    np.testing.assert_allclose(tab["max_n_per_mm"] / tab["min_n_per_mm"], tab["ratio"], atol=0.1)
    # and the normalisation preserves the ratio, except the one row flagged in the data
    r_norm = tab["max_normalized"] / tab["min_normalized"]
    ok = np.isfinite(r_norm)
    bad = ok & ~np.isclose(r_norm, tab["ratio"], atol=0.12)
    assert [tab["reference"][i] for i in np.flatnonzero(bad)] == ["Sadati et al. 2015"]
    assert len(tab["reference"]) == 19
