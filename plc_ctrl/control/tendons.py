"""What the host commands to each tendon: one :class:`TendonDriver` per tendon group.

A driver holds the group's setpoint (mode, actuator position, tension), the motion it is
following (a ruckig ramp, computed once and sampled every tick) and the group's programmed
stiffness: the tension its joints are locked at (``target_tension_n``), or slack.

- release: a position ramp to ``released_position_mm`` (the tendon goes slack, the joints free);
- lock: a ramp to the target tension, then hold;
- hold: stay at a position (the measured one after a fault, so nothing jumps).
"""

from __future__ import annotations

from dataclasses import dataclass

from firmware_protocol import Mode
from plc_ctrl.config import TendonGroupConfig

from . import safety
from .trajectory import AxisLimits, Move


@dataclass
class TendonDriver:
    group: TendonGroupConfig
    target_tension_n: float  # what a lock pulls this group to: its programmed stiffness
    mode: Mode = Mode.POSITION
    position_mm: float | None = None  # the commanded actuator position; None: nothing sent yet
    tension_n: float = 0.0  # the commanded tension (TENSION mode)
    ramp: Move | None = None
    ramp_kind: str = ""  # "release" / "lock"
    slack: bool = False  # programmed slack: the group is left released (its joints compliant)

    @property
    def name(self) -> str:
        return self.group.name

    def _limits(self) -> AxisLimits:
        g = self.group
        return AxisLimits(g.max_speed_mm_s, g.max_accel_mm_s2, g.max_jerk_mm_s3)

    def _position_ramp(self, target_mm: float, measured_mm: float | None, now_s: float) -> Move:
        start = self.position_mm if self.position_mm is not None else measured_mm
        if start is None:
            start = target_mm
        # a start above the limit (a reading, an overshoot) may still move down; never further up
        return Move(start, target_mm, self._limits(), now_s, upper=max(safety.max_tendon_position_mm(self.group), start))

    def lock_position_mm(self) -> float:
        """The actuator position at which the tendon holds the target tension."""
        g = self.group
        return min(g.slack_position_mm + self.target_tension_n / g.stiffness_n_per_mm, safety.max_tendon_position_mm(g))

    def start_release(self, now_s: float, measured_mm: float | None) -> None:
        self.mode = Mode.POSITION
        self.ramp = self._position_ramp(self.group.released_position_mm, measured_mm, now_s)
        self.ramp_kind = "release"

    def start_lock(self, now_s: float, measured_mm: float | None) -> None:
        self.mode = Mode.POSITION
        self.ramp = self._position_ramp(self.lock_position_mm(), measured_mm, now_s)
        self.ramp_kind = "lock"

    def hold(self, position_mm: float) -> None:
        self.mode = Mode.POSITION
        self.position_mm = position_mm
        self.ramp = None
        self.ramp_kind = ""

    def sample(self, now_s: float) -> None:
        """Advance the commanded setpoint along the ramp (called once a tick)."""
        if self.ramp is not None:
            self.position_mm = self.ramp.position_at(now_s)

    def ramp_done(self, now_s: float) -> bool:
        return self.ramp is None or self.ramp.done(now_s)

    def ramp_duration_s(self) -> float:
        return 0.0 if self.ramp is None else self.ramp.duration_s

    def lock_reached(self, measured_tension_n: float) -> bool:
        """The lock holds: at the lock tension (and at what the programmed stiffness asks)."""
        g = self.group
        return measured_tension_n >= min(g.lock_tension_min_n, self.target_tension_n - tension_tolerance_n(self))


def tension_tolerance_n(driver: TendonDriver) -> float:
    return max(0.5, 0.05 * driver.target_tension_n)
