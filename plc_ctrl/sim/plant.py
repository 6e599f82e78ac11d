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
    shaft_delta_rad: float  # how far the shaft (and so the driven joint) turned this step
    free_joints: tuple[int, ...]  # 1-based, after the step's tendon update
    driven_joint: int | None
    ambiguous: bool


class SimChain:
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
        self.engaged = np.zeros(cfg.n_joints, dtype=bool)
        self.jammed = np.zeros(cfg.n_joints, dtype=bool)  # fault injection: joint will not turn
        self.ambiguous_events: list[tuple[float, tuple[int, ...], int]] = []
        self.update_tensions()
        self.engaged = self._engaged_now()

    def group_tension_n(self, gi: int) -> float:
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
        if newly.any():
            self.q_rad[newly] = np.round(self.q_rad[newly] / self.tooth_rad) * self.tooth_rad
        self.engaged = engaged
        free = np.flatnonzero(~engaged)
        free_joints = tuple(int(j) + 1 for j in free)

        want = self.shaft.wanted_step_rad(dt_s)
        driven = None
        delta = 0.0
        ambiguous = False
        self.shaft.stalled = False
        self.shaft.torque_nmm = 0.0
        if want != 0.0:
            if len(free) == 0 or self.jammed[free[0]]:
                self.shaft.stalled = True
                self.shaft.torque_nmm = math.copysign(self.shaft.torque_limit_nmm, want)
            else:
                driven = int(free[0]) + 1
                ambiguous = len(free) > 1
                if ambiguous:
                    self.ambiguous_events.append((now_s, free_joints, driven))
                delta = want
                self.shaft.angle_rad += delta
                self.q_rad[free[0]] += delta
        return PlantStep(self.cfg.name, delta, free_joints, driven, ambiguous)

    def q_deg(self) -> list[float]:
        """True joint angles in [0, 360), rounded to µdeg so a tooth reads as a clean number."""
        return [round(float(math.degrees(q)) % 360.0, 6) % 360.0 for q in self.q_rad]
