"""The chain plant: which joints are engaged, and where the shaft turns them.

- A joint is engaged (its rings meshed) while its group's tendon tension is at or above the
  group's engage threshold; engaging snaps it to the nearest tooth (the ring cams onto it).
- The shaft turns a free joint only when it is its chain's only free joint (the whole distal
  section turns as one body). With no joint free the shaft stalls. With two or more free the
  motion is undetermined: the sim turns the most proximal free joint, deterministically, and
  records that it had to choose.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from plc_ctrl.config import ChainConfig

from .nodes import ShaftNode, TendonNode


@dataclass(frozen=True)
class PlantStep:
    """What one physics step did to a chain, for the invariant checks."""

    chain: str
    motor_delta_rad: float  # how far the shaft motor turned this step
    joint_delta_rad: float  # how far the driven joint turned this step
    free_joints: tuple[int, ...]  # 1-based, after the step's tendon update
    driven_joint: int | None
    ambiguous: bool


class SimChain:
    """One chain: tendons → engagement → the shaft's twist and the free joint's friction.

    The flexible shaft is a torsional spring (``torsional_stiffness_nmm_per_rad``) between the
    motor and the last unit. With one joint free, that joint turns once the twist torque beats
    its Coulomb friction (``friction_nmm``): it lags the motor by friction/stiffness. With none
    free the motor only winds the shaft up, to the node's torque limit: a stall.
    """

    def __init__(self, cfg: ChainConfig, tendons: dict[str, TendonNode], shaft: ShaftNode,
                 q_rad: np.ndarray | None = None):
        self.cfg = cfg
        self.tendons = tendons  # by group name
        self.shaft = shaft
        self.tooth_rad = cfg.tooth_rad
        self.q_rad = np.array(cfg.initial_q_rad if q_rad is None else q_rad, dtype=float)
        self._group_of_joint = np.empty(cfg.n_joints, dtype=int)
        for gi, g in enumerate(cfg.groups):
            for j in g.joints:
                self._group_of_joint[j - 1] = gi
        self.twist_rad = 0.0  # motor angle minus the shaft's far end
        self.snapped = np.zeros(len(cfg.groups), dtype=bool)  # fault injection: tendon broken
        self.jammed = np.zeros(cfg.n_joints, dtype=bool)  # fault injection: joint will not turn
        self.ambiguous_events: list[tuple[float, tuple[int, ...], int]] = []
        self.update_tensions()
        self.engaged = self._engaged_now()

    def group_tension_n(self, gi: int) -> float:
        if self.snapped[gi]:
            return 0.0
        g = self.cfg.groups[gi]
        node = self.tendons[g.name]
        return max(0.0, g.stiffness_n_per_mm * (node.position_mm - g.slack_position_mm))

    def update_tensions(self) -> None:
        for gi, g in enumerate(self.cfg.groups):
            self.tendons[g.name].tension_n = self.group_tension_n(gi)

    def _engaged_now(self) -> np.ndarray:
        engaged_group = np.array([self.tendons[g.name].tension_n >= g.engage_tension_n for g in self.cfg.groups])
        return engaged_group[self._group_of_joint]

    def step(self, now_s: float, dt_s: float) -> PlantStep:
        for node in self.tendons.values():
            node.move(dt_s)
        self.update_tensions()
        for node in self.tendons.values():
            node.check_limits()
        engaged = self._engaged_now()
        newly = engaged & ~self.engaged
        if newly.any():  # the ring cams onto the nearest tooth
            self.q_rad[newly] = np.round(self.q_rad[newly] / self.tooth_rad) * self.tooth_rad
        self.engaged = engaged
        free = np.flatnonzero(~engaged)
        free_joints = tuple(int(j) + 1 for j in free)

        sc = self.cfg.shaft
        k = sc.torsional_stiffness_nmm_per_rad
        want = self.shaft.wanted_step_rad(dt_s)
        twist_try = self.twist_rad + want
        driven = None
        joint_delta = 0.0
        ambiguous = False
        if len(free) and not self.jammed[free[0]]:
            driven = int(free[0]) + 1
            ambiguous = len(free) > 1
            slip_limit = sc.friction_nmm / k
            if abs(twist_try) > slip_limit:  # the joint turns until friction balances the twist
                joint_delta = twist_try - math.copysign(slip_limit, twist_try)
                self.q_rad[free[0]] += joint_delta
                twist_try -= joint_delta
            if ambiguous and joint_delta != 0.0:
                self.ambiguous_events.append((now_s, free_joints, driven))
            motor_delta = want
        else:
            max_twist = self.shaft.torque_limit_nmm / k
            clipped = max(-max_twist, min(max_twist, twist_try))
            motor_delta = want - (twist_try - clipped)
            twist_try = clipped
        self.twist_rad = twist_try
        self.shaft.angle_rad += motor_delta
        self.shaft.torque_nmm = k * self.twist_rad
        at_limit = abs(self.shaft.torque_nmm) >= self.shaft.torque_limit_nmm - 1e-9
        self.shaft.update_stall(at_limit and motor_delta != want, dt_s)
        return PlantStep(self.cfg.name, motor_delta, joint_delta, free_joints, driven, ambiguous)

    def q_deg(self) -> list[float]:
        """True joint angles in [0, 360), rounded to µdeg so a tooth reads as a clean number."""
        return [round(float(math.degrees(q)) % 360.0, 6) % 360.0 for q in self.q_rad]
