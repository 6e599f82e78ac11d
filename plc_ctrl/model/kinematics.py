"""Unit and chain kinematics of PLC robots (paper Section IV, eqs. 1-5).

A unit is a rigid bent spine: centre-curve length ``L`` (mm) and bend ``beta`` (rad).
Joint ``j`` is where unit ``j`` sits on unit ``j-1``; the joint angle ``q_j`` turns
unit ``j`` about the exit axis (z) of unit ``j-1``.  One unit's exit frame in its base
frame is::

    R = RotZ(q) @ RotY(beta)
    p = (L / beta) * [(1 - cos beta) cos q, (1 - cos beta) sin q, sin beta]

evaluated in a form that is exact and smooth at ``beta = 0`` (a straight unit of length
``L``).  The chain is ``T = T_1(q_1) ... T_n(q_n)`` and a tool at ``tool_mm`` in the end
frame sits at ``R_e @ tool_mm + p_e``.

Everything here is pure numpy and vectorised over configurations: the only Python loops
run over the joints of a chain.  Units: mm and rad.
"""
from __future__ import annotations

from dataclasses import dataclass, field
import hashlib
import math

import numpy as np

__all__ = [
    "ChainGeometry",
    "rpy_matrix",
    "rot_z",
    "rot_y",
    "unit_exit_offset_mm",
    "unit_transform",
    "chain_fk",
    "chain_frames",
    "joint_axes",
    "wrap_angle_rad",
    "angle_distance_rad",
    "tooth_angles_rad",
    "snap_to_teeth",
]


# --------------------------------------------------------------------------- helpers
def rpy_matrix(roll_rad: float, pitch_rad: float, yaw_rad: float) -> np.ndarray:
    """Rotation from roll, pitch, yaw (about x, y, z of the fixed frame, in that order): Rz·Ry·Rx."""
    return rot_z(yaw_rad) @ rot_y(pitch_rad) @ _rot_x(roll_rad)


def _rot_x(a_rad: float) -> np.ndarray:
    c, s = math.cos(a_rad), math.sin(a_rad)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def wrap_angle_rad(a):
    """Wrap angles to [-pi, pi)."""
    a = np.asarray(a, dtype=float)
    return (a + np.pi) % (2.0 * np.pi) - np.pi


def angle_distance_rad(a, b):
    """Wrap-aware absolute angular distance in [0, pi] (324 deg is 36 deg from 0 deg)."""
    return np.abs(wrap_angle_rad(np.asarray(a, dtype=float) - np.asarray(b, dtype=float)))


def tooth_angles_rad(teeth: int) -> np.ndarray:
    """The ``teeth`` rest angles of a locking ring: 0, 2pi/N, ..., (N-1) 2pi/N."""
    if int(teeth) < 1:
        raise ValueError(f"teeth must be >= 1, got {teeth}")
    return np.arange(int(teeth)) * (2.0 * np.pi / int(teeth))


def snap_to_teeth(q_rad, teeth: int):
    """Nearest tooth index (0..N-1, int64) for each angle, wrap-aware."""
    step = 2.0 * np.pi / int(teeth)
    return np.rint(np.asarray(q_rad, dtype=float) / step).astype(np.int64) % int(teeth)


def rot_z(q_rad):
    """RotZ for every element of ``q_rad``: shape (..., 3, 3)."""
    q = np.asarray(q_rad, dtype=float)
    c, s = np.cos(q), np.sin(q)
    z, o = np.zeros_like(q), np.ones_like(q)
    return np.stack(
        [np.stack([c, -s, z], -1), np.stack([s, c, z], -1), np.stack([z, z, o], -1)], -2
    )


def rot_y(b_rad):
    """RotY for every element of ``b_rad``: shape (..., 3, 3)."""
    b = np.asarray(b_rad, dtype=float)
    c, s = np.cos(b), np.sin(b)
    z, o = np.zeros_like(b), np.ones_like(b)
    return np.stack(
        [np.stack([c, z, s], -1), np.stack([z, o, z], -1), np.stack([-s, z, c], -1)], -2
    )


def arc_coefficients(length_mm, beta_rad):
    """(L/beta)(1-cos beta) and (L/beta) sin beta, exact at beta = 0.

    (1 - cos b)/b = sin(b/2) * sinc(b/2)   and   sin(b)/b = sinc(b), with
    sinc(x) = sin(x)/x (numpy's sinc is normalised, hence the /pi).
    """
    L = np.asarray(length_mm, dtype=float)
    b = np.asarray(beta_rad, dtype=float)
    radial = L * np.sin(b / 2.0) * np.sinc(b / (2.0 * np.pi))
    axial = L * np.sinc(b / np.pi)
    return radial, axial


def unit_exit_offset_mm(length_mm, beta_rad) -> np.ndarray:
    """Exit point of a unit at q = 0 in its base frame: (radial, 0, axial)."""
    r, a = arc_coefficients(length_mm, beta_rad)
    r, a = np.broadcast_arrays(r, a)
    return np.stack([r, np.zeros_like(r), a], -1)


def unit_transform(q_rad, length_mm, beta_rad):
    """Exit frame of one unit in its base frame (paper eqs. 1-2).

    Broadcasts over ``q_rad`` (and over ``length_mm`` / ``beta_rad`` if arrays).
    Returns ``(R, p)`` with shapes ``(..., 3, 3)`` and ``(..., 3)``.
    """
    q = np.asarray(q_rad, dtype=float)
    q, L, b = np.broadcast_arrays(q, np.asarray(length_mm, float), np.asarray(beta_rad, float))
    radial, axial = arc_coefficients(L, b)
    cq, sq = np.cos(q), np.sin(q)
    cb, sb = np.cos(b), np.sin(b)
    z = np.zeros_like(q)
    R = np.stack(
        [
            np.stack([cq * cb, -sq, cq * sb], -1),
            np.stack([sq * cb, cq, sq * sb], -1),
            np.stack([-sb, z, cb], -1),
        ],
        -2,
    )
    p = np.stack([radial * cq, radial * sq, axial], -1)
    return R, p


def _per_unit(value, n: int, name: str) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 0:
        return np.full(n, float(arr))
    if arr.shape != (n,):
        raise ValueError(f"{name}: expected a scalar or {n} values, got shape {arr.shape}")
    return arr


def _chain_inputs(q_rad, length_mm, beta_rad):
    """(M, n) angles, whether one configuration was given, and per-unit lengths and bends."""
    q = np.asarray(q_rad, dtype=float)
    q2 = np.atleast_2d(q)
    if q2.ndim != 2:
        raise ValueError(f"q_rad: expected shape (M, n) or (n,), got {q.shape}")
    n = q2.shape[1]
    return q2, q.ndim == 1, _per_unit(length_mm, n, "length_mm"), _per_unit(beta_rad, n, "beta_rad")


def chain_frames(q_rad, length_mm, beta_rad):
    """All intermediate frames of a chain.

    ``q_rad`` has shape (M, n) or (n,).  Returns ``(R, p)`` of shapes (M, n+1, 3, 3) and
    (M, n+1, 3) (or without the M axis): index 0 is the base frame, index i the exit frame of
    unit i.  Frame i-1's z axis is the joint axis ``v_i`` of unit i (paper eq. 12).
    """
    q2, single, L, b = _chain_inputs(q_rad, length_mm, beta_rad)
    M, n = q2.shape
    Rs = np.empty((M, n + 1, 3, 3))
    ps = np.empty((M, n + 1, 3))
    Rs[:, 0] = np.eye(3)
    ps[:, 0] = 0.0
    Ru, pu = unit_transform(q2, L, b)  # every unit of every configuration at once: (M, n, 3, 3), (M, n, 3)
    for j in range(n):  # loop over joints only: the product down the chain
        ps[:, j + 1] = ps[:, j] + (Rs[:, j] @ pu[:, j, :, None])[..., 0]
        Rs[:, j + 1] = Rs[:, j] @ Ru[:, j]
    if single:
        return Rs[0], ps[0]
    return Rs, ps


def chain_fk(q_rad, length_mm, beta_rad, tool_mm=None):
    """Chain forward kinematics (paper eqs. 3-5).

    ``q_rad``: (M, n) or (n,).  ``length_mm`` / ``beta_rad``: scalars or per-unit arrays of
    length n.  ``tool_mm``: tool point in the end frame; when given, ``p`` is the tool tip.
    Returns ``(R (M,3,3), p (M,3))`` or ``((3,3), (3,))`` for a single configuration.
    """
    q2, single, L, b = _chain_inputs(q_rad, length_mm, beta_rad)
    M, n = q2.shape
    R = np.broadcast_to(np.eye(3), (M, 3, 3)).copy()
    p = np.zeros((M, 3))
    for j in range(n):
        Rj, pj = unit_transform(q2[:, j], L[j], b[j])
        p = p + np.einsum("mab,mb->ma", R, pj)
        R = R @ Rj
    if tool_mm is not None:
        t = np.asarray(tool_mm, dtype=float).reshape(3)
        p = p + R @ t
    if single:
        return R[0], p[0]
    return R, p


def joint_axes(q_rad, length_mm, beta_rad):
    """Axis ``v_i`` (world frame) at the base of every unit: (M, n, 3) or (n, 3)."""
    R, _ = chain_frames(q_rad, length_mm, beta_rad)
    return R[..., :-1, :, 2]


# --------------------------------------------------------------------------- geometry
def _ro(a) -> np.ndarray:
    a = np.array(a, dtype=float)
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class ChainGeometry:
    """Everything the model layer needs to know about one chain.

    Units: mm, rad, MPa, N, N/mm.  Defaults are the paper's Table I and Section VI values
    where the paper gives them; the others are marked *assumed* (see docs/models.md).

    Fields
    ------
    name: chain name.
    length_mm: (n,) centre-curve length of every unit (Table I: 30).
    beta_rad: (n,) bend of every unit (Table I: 30 deg).
    teeth: N teeth of every locking ring of the chain (paper: 10).
    tool_mm: (3,) tool point in the end frame.
    spine_outer_diameter_mm / spine_inner_diameter_mm: spine tube (Table I: 8 / 2).
    youngs_modulus_mpa: spine resin (Table I: 100-130; default 100, the value that
        reproduces the measured 15 N/mm with the paper's polar moment).
    poisson_ratio: *assumed* 0.35 (ABS); gives G = E / (2 (1 + nu)) for torsion.
    tendon_radius_mm: radius of the tendon holes on the ring (paper: 6).
    fulcrum_radius_mm: distance of the tipping fulcrum from the axis; None = the tendon
        radius (the paper's 6 mm in F_th = 2*6*T/20).
    fulcrum_height_mm: height of the load point above the fulcrum in the single-unit push
        experiment (paper: 20); also the lever used for the single-unit firmed stiffness.
    tendon_stiffness_n_per_mm: *assumed* 10, axial stiffness of one tendon leg (sets the
        loosening stiffness; the paper gives no value).
    loose_joint_stiffness_nmm_per_rad: *assumed* 340, rotational stiffness of an open
        joint from the shaft and skin alone (340 / 20^2 = 0.85 N/mm, the paper's
        minimum stiffness, at the 20 mm push point).
    skin_outer_diameter_mm / skin_inner_diameter_mm: origami skin (Table I: 22 / 17).
    skin_thickness_mm: *assumed* 0.2; skin_shear_modulus_mpa: *assumed* 1000 (PET film).
    second_moment: "polar" (paper's reading, J = pi (D^4 - d^4) / 32, default) or "area"
        (I = pi (D^4 - d^4) / 64, the textbook bending moment).
    joint_groups: 0-based joint indices of each tendon group; default one group per joint.
    lock_tension_n: tendon tension of every joint when locked, scalar or (n,) (a joint's
        value is its group's tension); default 50 N (the paper's multi-unit experiments).
        Used when a caller does not pass a tension (e.g. ``plc stiffness``).
    max_tension_n: the most tension each joint's tendon may be given, scalar or (n,) (a
        joint's value is its group's ``max_tension_n``); default no limit (inf).
    """

    name: str
    length_mm: np.ndarray
    beta_rad: np.ndarray
    teeth: int = 10
    tool_mm: np.ndarray = field(default_factory=lambda: np.zeros(3))
    spine_outer_diameter_mm: float = 8.0
    spine_inner_diameter_mm: float = 2.0
    youngs_modulus_mpa: float = 100.0
    poisson_ratio: float = 0.35
    tendon_radius_mm: float = 6.0
    fulcrum_radius_mm: float | None = None
    fulcrum_height_mm: float = 20.0
    tendon_stiffness_n_per_mm: float = 10.0
    loose_joint_stiffness_nmm_per_rad: float = 340.0
    skin_outer_diameter_mm: float = 22.0
    skin_inner_diameter_mm: float = 17.0
    skin_thickness_mm: float = 0.2
    skin_shear_modulus_mpa: float = 1000.0
    second_moment: str = "polar"
    joint_groups: tuple = ()
    lock_tension_n: np.ndarray | float = 50.0
    # where the chain's base sits in the robot frame: p_robot = base_rotation @ p_chain + base_position_mm.
    # Every model function works in the chain's own frame; these convert at the edges.
    base_rotation: np.ndarray = field(default_factory=lambda: np.eye(3))
    base_position_mm: np.ndarray = field(default_factory=lambda: np.zeros(3))
    max_tension_n: np.ndarray | float = math.inf

    def __post_init__(self):
        L = np.atleast_1d(np.asarray(self.length_mm, dtype=float))
        n = L.shape[0]
        if L.ndim != 1 or n < 1:
            raise ValueError(f"{self.name}: length_mm must be a 1-D array of n >= 1 values")
        b = np.asarray(self.beta_rad, dtype=float)
        b = np.full(n, float(b)) if b.ndim == 0 else b
        if b.shape != (n,):
            raise ValueError(f"{self.name}: beta_rad has shape {b.shape}, expected ({n},)")
        if np.any(L <= 0):
            raise ValueError(f"{self.name}: length_mm must be > 0")
        t = np.asarray(self.tool_mm, dtype=float).reshape(-1)
        if t.shape != (3,):
            raise ValueError(f"{self.name}: tool_mm must have 3 values")
        if int(self.teeth) < 1:
            raise ValueError(f"{self.name}: teeth must be >= 1")
        if not self.spine_outer_diameter_mm > self.spine_inner_diameter_mm >= 0:
            raise ValueError(f"{self.name}: need spine outer diameter > inner diameter >= 0")
        if self.second_moment not in ("polar", "area"):
            raise ValueError(f"{self.name}: second_moment must be 'polar' or 'area'")
        groups = self.joint_groups or tuple((j,) for j in range(n))
        groups = tuple(tuple(int(j) for j in g) for g in groups)
        seen = [j for g in groups for j in g]
        if any(j < 0 or j >= n for j in seen) or len(seen) != len(set(seen)):
            raise ValueError(f"{self.name}: joint_groups must be disjoint indices in [0, {n})")
        object.__setattr__(self, "length_mm", _ro(L))
        object.__setattr__(self, "beta_rad", _ro(b))
        object.__setattr__(self, "tool_mm", _ro(t))
        object.__setattr__(self, "teeth", int(self.teeth))
        object.__setattr__(self, "joint_groups", groups)
        T = np.asarray(self.lock_tension_n, dtype=float)
        T = np.full(n, float(T)) if T.ndim == 0 else T
        if T.shape != (n,) or np.any(T < 0):
            raise ValueError(f"{self.name}: lock_tension_n must be >= 0, scalar or {n} values")
        object.__setattr__(self, "lock_tension_n", _ro(T))
        Rb = np.asarray(self.base_rotation, dtype=float)
        pb = np.asarray(self.base_position_mm, dtype=float).reshape(-1)
        if Rb.shape != (3, 3) or not np.allclose(Rb @ Rb.T, np.eye(3), atol=1e-9) or np.linalg.det(Rb) < 0:
            raise ValueError(f"{self.name}: base_rotation must be a 3x3 rotation matrix")
        if pb.shape != (3,):
            raise ValueError(f"{self.name}: base_position_mm must have 3 values")
        object.__setattr__(self, "base_rotation", _ro(Rb))
        object.__setattr__(self, "base_position_mm", _ro(pb))
        Tmax = np.asarray(self.max_tension_n, dtype=float)
        Tmax = np.full(n, float(Tmax)) if Tmax.ndim == 0 else Tmax
        if Tmax.shape != (n,) or np.any(np.isnan(Tmax)) or np.any(Tmax <= 0):
            raise ValueError(f"{self.name}: max_tension_n must be > 0, scalar or {n} values")
        object.__setattr__(self, "max_tension_n", _ro(Tmax))

    # ---- derived quantities
    @property
    def n(self) -> int:
        return int(self.length_mm.shape[0])

    @property
    def fulcrum_mm(self) -> float:
        return float(self.tendon_radius_mm if self.fulcrum_radius_mm is None else self.fulcrum_radius_mm)

    @property
    def shear_modulus_mpa(self) -> float:
        return self.youngs_modulus_mpa / (2.0 * (1.0 + self.poisson_ratio))

    @property
    def area_mm2(self) -> float:
        D, d = self.spine_outer_diameter_mm, self.spine_inner_diameter_mm
        return math.pi * (D**2 - d**2) / 4.0

    @property
    def bending_moment_mm4(self) -> float:
        """The second moment used in L^3/(3EI): polar J (paper) or area I (textbook)."""
        D, d = self.spine_outer_diameter_mm, self.spine_inner_diameter_mm
        I_area = math.pi * (D**4 - d**4) / 64.0
        return 2.0 * I_area if self.second_moment == "polar" else I_area

    @property
    def individually_controllable(self) -> np.ndarray:
        """Boolean (n,): joints whose tendon group has exactly one joint."""
        mask = np.ones(self.n, dtype=bool)
        for g in self.joint_groups:
            if len(g) > 1:
                mask[list(g)] = False
        return mask

    def tooth_angles_rad(self) -> np.ndarray:
        return tooth_angles_rad(self.teeth)

    # ---- the robot frame (the chain's base pose)
    def to_robot_mm(self, p_chain_mm):
        """Points (..., 3) in the chain's frame → the robot frame."""
        return np.asarray(p_chain_mm, float) @ self.base_rotation.T + self.base_position_mm

    def to_chain_mm(self, p_robot_mm):
        """Points (..., 3) in the robot frame → the chain's frame."""
        return (np.asarray(p_robot_mm, float) - self.base_position_mm) @ self.base_rotation

    def vector_to_chain(self, v_robot):
        """Directions or forces (..., 3) in the robot frame → the chain's frame."""
        return np.asarray(v_robot, float) @ self.base_rotation

    def robot_fk(self, q_rad, tool: bool = True):
        """Forward kinematics in the robot frame: ``(R, p)`` of the tool (or the end frame)."""
        R, p = self.fk(q_rad, tool)
        return self.base_rotation @ R, self.to_robot_mm(p)

    def fk(self, q_rad, tool: bool = True):
        return chain_fk(q_rad, self.length_mm, self.beta_rad, self.tool_mm if tool else None)

    def kinematic_key(self) -> str:
        """Hash of what the workspace depends on (lengths, bends, teeth, tool)."""
        h = hashlib.sha256()
        for arr in (self.length_mm, self.beta_rad, self.tool_mm):
            h.update(np.ascontiguousarray(arr, dtype="<f8").tobytes())
        h.update(str(self.teeth).encode())
        return h.hexdigest()[:24]

    def replace(self, **changes) -> "ChainGeometry":
        import dataclasses

        return dataclasses.replace(self, **changes)

    @classmethod
    def paper_arm(cls, n: int = 5, name: str = "arm", **kw) -> "ChainGeometry":
        """The paper's arm: n units, L = 30 mm, beta = 30 deg, 10 teeth, Table I."""
        return cls(name=name, length_mm=np.full(n, 30.0), beta_rad=np.full(n, math.radians(30.0)), **kw)
