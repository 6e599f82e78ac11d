"""What the host commands to each tendon: one :class:`TendonDriver` per tendon group.

A driver holds the group's setpoint (mode, actuator position, tension), the motion it is
following (a ruckig ramp, computed once and sampled every tick) and the group's programmed
stiffness: the tension its joints are locked at (``target_tension_n``), or slack.

- release: a POSITION ramp to ``released_position_mm`` (the tendon goes slack, the joints free);
- lock (or a stiffness change): a TENSION-mode ramp of the tension target, jerk-limited like the
  position moves (the position limits times the tendon stiffness), from where the tension is to
  the target; the node regulates to it with its own load cell and never drives past the
  position sent with it (the position at ``max_tension_n``). Once there the host holds the
  actuator in POSITION mode where it measured it, so a load stretches the tendon and shows as a
  tension rise (the overload watch reads it);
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
    settle_from: int = 0  # the node's sample count when the lock went to hold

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

    def _tension_limits(self) -> AxisLimits:
        g, k = self.group, self.group.stiffness_n_per_mm
        return AxisLimits(k * g.max_speed_mm_s, k * g.max_accel_mm_s2, k * g.max_jerk_mm_s3)

    def tension_ramp(self, start_n: float, target_n: float, now_s: float) -> Move:
        g = self.group
        start = min(max(start_n, 0.0), g.max_tension_n)
        return Move(start, target_n, self._tension_limits(), now_s, lower=0.0, upper=g.max_tension_n)

    def expected_position_mm(self, tension_n: float) -> float:
        """Where the actuator sits at this tension with every ring of the group meshed."""
        g = self.group
        return g.slack_position_mm + tension_n / g.stiffness_n_per_mm

    def start_release(self, now_s: float, measured_mm: float | None) -> None:
        if self.mode == Mode.TENSION:  # from a tension ramp: start where the actuator is
            self.position_mm = None
        self.mode = Mode.POSITION
        self.tension_n = 0.0
        self.ramp = self._position_ramp(self.group.released_position_mm, measured_mm, now_s)
        self.ramp_kind = "release"

    def start_lock(self, now_s: float, measured_tension_n: float) -> None:
        """Ramp to the programmed tension in TENSION mode (from the tension commanded, if already
        in TENSION mode, else from the measured one: no jump either way)."""
        start = self.tension_n if self.mode == Mode.TENSION else measured_tension_n
        self.ramp = self.tension_ramp(start, self.target_tension_n, now_s)
        self.ramp_kind = "lock"
        self.mode = Mode.TENSION
        self.tension_n = self.ramp.start
        self.position_mm = safety.max_tendon_position_mm(self.group)  # the travel the node may use
        self.slack = False

    def hold(self, position_mm: float) -> None:
        self.mode = Mode.POSITION
        self.position_mm = position_mm
        self.tension_n = 0.0
        self.ramp = None
        self.ramp_kind = ""

    def sample(self, now_s: float) -> None:
        """Advance the commanded setpoint along the ramp (called once a tick)."""
        if self.ramp is None:
            return
        if self.mode == Mode.TENSION:
            self.tension_n = self.ramp.position_at(now_s)
        else:
            self.position_mm = self.ramp.position_at(now_s)

    def ramp_done(self, now_s: float) -> bool:
        return self.ramp is None or self.ramp.done(now_s)

    def ramp_duration_s(self) -> float:
        return 0.0 if self.ramp is None else self.ramp.duration_s

    def lock_reached(self, measured_tension_n: float) -> bool:
        """The node has brought the tension to the programmed one (within the tolerance)."""
        return abs(measured_tension_n - self.target_tension_n) <= tension_tolerance_n(self)


def tension_tolerance_n(driver: TendonDriver) -> float:
    """How close to its target a lock's measured tension must come (1 %, at least 0.3 N)."""
    return max(0.3, 0.01 * driver.target_tension_n)
