"""Jerk-limited point-to-point moves on one axis (ruckig), sampled on the controller's clock.

Each move is computed once, offline, from rest to rest; the controller samples it at
``now_s - start_s``. Ruckig ignores position limits, so the extrema are checked here.
``intermediate_positions`` is never set: the community build would send the problem to a
remote service.
"""

from __future__ import annotations

from dataclasses import dataclass

from ruckig import InputParameter, Result, Ruckig, Trajectory


class TrajectoryError(ValueError):
    pass


@dataclass(frozen=True)
class AxisLimits:
    max_velocity: float
    max_acceleration: float
    max_jerk: float


class Move:
    """A rest-to-rest move from ``start`` to ``target`` that begins at ``start_s``."""

    def __init__(self, start: float, target: float, limits: AxisLimits, start_s: float,
                 lower: float | None = None, upper: float | None = None):
        self.start = float(start)
        self.target = float(target)
        self.start_s = float(start_s)
        inp = InputParameter(1)
        inp.current_position = [self.start]
        inp.current_velocity = [0.0]
        inp.current_acceleration = [0.0]
        inp.target_position = [self.target]
        inp.target_velocity = [0.0]
        inp.target_acceleration = [0.0]
        inp.max_velocity = [limits.max_velocity]
        inp.max_acceleration = [limits.max_acceleration]
        inp.max_jerk = [limits.max_jerk]
        self._traj = Trajectory(1)
        result = Ruckig(1).calculate(inp, self._traj)
        if result not in (Result.Working, Result.Finished):
            raise TrajectoryError(f"ruckig could not plan {self.start} -> {self.target}: {result}")
        self.duration_s = float(self._traj.duration)
        ext = self._traj.position_extrema[0]
        if lower is not None and ext.min < lower - 1e-9:
            raise TrajectoryError(f"move {self.start} -> {self.target} dips to {ext.min}, below {lower}")
        if upper is not None and ext.max > upper + 1e-9:
            raise TrajectoryError(f"move {self.start} -> {self.target} reaches {ext.max}, above {upper}")

    def position_at(self, now_s: float) -> float:
        t = now_s - self.start_s
        if t <= 0.0:
            return self.start
        if t >= self.duration_s:
            return self.target
        pos, _vel, _acc = self._traj.at_time(t)
        return float(pos[0])

    def done(self, now_s: float) -> bool:
        return now_s - self.start_s >= self.duration_s
