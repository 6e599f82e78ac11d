"""Robot description: YAML → frozen dataclasses, strictly validated.

Every error names the file and the key path, e.g.
``config/pipe_robot.yaml: chains[0].units[3].beta_deg: must be in [0, 90), got 120``.
Unknown keys are errors (Klipper-style strict config): a typo must not silently fall back
to a default on a robot.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from firmware_protocol import NODE_HARD_LIMITS, TENDON_TRAVEL_MM, NodeKind, ParamId
from plc_ctrl.busload import check_bus_budget
from plc_ctrl.model.teeth import flank_slope
from plc_ctrl.reader import ConfigError, Reader, describe, format_int, load_yaml, parse_yaml_bytes, read_regular_file, short_repr
from plc_ctrl.reader import fmt as _fmt

_Reader = Reader  # the old private name, for code written against it

__all__ = ["ConfigError", "Reader", "load_yaml", "load_config", "parse_config", "RobotConfig", "ChainConfig",
           "UnitConfig", "TendonGroupConfig", "ShaftConfig", "SafetyConfig", "BusConfig"]

# A node's own speed limit sits above the trajectories' so tracking never trips it.
NODE_SPEED_MARGIN = 1.5

# Physical bounds the reader enforces: far outside any real PLC robot, yet tight enough that no
# denormal, astronomically large or vanishing value reaches the kinematics, the planner or ruckig.
MAX_LENGTH_MM = 1000.0  # a unit's length, diameters, radii, heights
MIN_LENGTH_MM = 0.1
MAX_TOOL_MM = 10_000.0  # each coordinate of tool_mm
MAX_UNITS = 1000  # per chain
MAX_ACCEL_MM_S2 = 1e6
MAX_JERK_MM_S3 = 1e8
MIN_SPEED_MM_S = 0.01
MAX_ACCEL_DEG_S2 = 1e6
MAX_JERK_DEG_S3 = 1e8
MIN_SPEED_DEG_S = 0.1
MIN_TENSION_N = 0.01  # engage, lock and free thresholds
MAX_TENDON_STIFFNESS_N_PER_MM = 1e5
MAX_TORSIONAL_STIFFNESS_NMM_PER_RAD = 1e9
MAX_MODULUS_MPA = 1e6  # steel is 2e5
_MAX_TENSION_N = NODE_HARD_LIMITS[(NodeKind.TENDON, ParamId.MAX_TENSION)]
# rounded down: 66.667 × 1.5 is written to the node as 100.001 mm/s, which it refuses
_MAX_TENDON_SPEED_MM_S = math.floor(NODE_HARD_LIMITS[(NodeKind.TENDON, ParamId.MAX_SPEED)] / NODE_SPEED_MARGIN
                                    * 1000) / 1000


# ---------------------------------------------------------------------------------------------
# dataclasses


@dataclass(frozen=True)
class UnitConfig:
    length_mm: float
    beta_rad: float
    teeth: int
    spine_outer_diameter_mm: float
    spine_inner_diameter_mm: float
    youngs_modulus_mpa: float
    tendon_radius_mm: float
    fulcrum_height_mm: float
    tooth_height_mm: float = 1.0  # the ring must lift this far before the teeth let go
    capture_window_rad: float = math.radians(16.2)  # a ring this close to a tooth cams onto it
    tooth_radius_mm: float = 5.0  # mean radius of the ring's teeth (torque about the axis → flank force)
    tooth_friction: float = 0.2  # flank friction coefficient (resin on resin)

    @property
    def tooth_rad(self) -> float:
        return 2.0 * math.pi / self.teeth


@dataclass(frozen=True)
class TendonGroupConfig:
    """One tendon and the linear actuator that pulls it; it locks/frees all its joints."""

    name: str
    chain: str
    joints: tuple[int, ...]  # 1-based joint numbers within the chain
    node_id: int
    released_position_mm: float
    locked_position_mm: float
    slack_position_mm: float  # physical: tendon becomes taut past this actuator position
    stiffness_n_per_mm: float  # physical: tendon stiffness once taut
    engage_tension_n: float  # at or above: rings meshed (joint locked)
    lock_tension_min_n: float  # a lock is verified only at or above this tension
    max_tension_n: float
    max_speed_mm_s: float
    max_accel_mm_s2: float
    max_jerk_mm_s3: float

    @property
    def locked_tension_n(self) -> float:
        """The tension the tendon holds at its locked position."""
        return self.stiffness_n_per_mm * (self.locked_position_mm - self.slack_position_mm)

    @property
    def is_multi_joint(self) -> bool:
        return len(self.joints) > 1


@dataclass(frozen=True)
class ShaftConfig:
    node_id: int
    max_speed_rad_s: float
    max_accel_rad_s2: float
    max_jerk_rad_s3: float
    torque_limit_nmm: float
    position_tolerance_rad: float
    # physical, used by the simulator: the flexible shaft's twist and the free joint's friction
    torsional_stiffness_nmm_per_rad: float = 2000.0
    friction_nmm: float = 20.0
    stall_time_s: float = 0.2  # the node latches STALL after this long at the torque limit


@dataclass(frozen=True)
class ChainConfig:
    name: str
    units: tuple[UnitConfig, ...]
    tool_mm: tuple[float, float, float]
    shaft: ShaftConfig
    groups: tuple[TendonGroupConfig, ...]
    initial_q_rad: tuple[float, ...]
    base_position_mm: tuple[float, float, float] = (0.0, 0.0, 0.0)  # the chain's base in the robot frame
    base_rpy_rad: tuple[float, float, float] = (0.0, 0.0, 0.0)  # roll, pitch, yaw (Rz·Ry·Rx)

    @property
    def n_joints(self) -> int:
        return len(self.units)

    @property
    def teeth(self) -> int:
        return self.units[0].teeth

    @property
    def tooth_rad(self) -> float:
        return 2.0 * math.pi / self.teeth

    def group_of_joint(self, joint: int) -> TendonGroupConfig:
        for g in self.groups:
            if joint in g.joints:
                return g
        raise KeyError(joint)

    def geometry(self):
        """The chain as the pure model layer sees it (plc_ctrl.model.ChainGeometry)."""
        from plc_ctrl.model import ChainGeometry
        from plc_ctrl.model.kinematics import rpy_matrix

        u0 = self.units[0]
        return ChainGeometry(
            name=self.name,
            length_mm=np.array([u.length_mm for u in self.units], dtype=float),
            beta_rad=np.array([u.beta_rad for u in self.units], dtype=float),
            teeth=self.teeth,
            tool_mm=np.array(self.tool_mm, dtype=float),
            spine_outer_diameter_mm=u0.spine_outer_diameter_mm,
            spine_inner_diameter_mm=u0.spine_inner_diameter_mm,
            youngs_modulus_mpa=u0.youngs_modulus_mpa,
            tendon_radius_mm=u0.tendon_radius_mm,
            fulcrum_height_mm=u0.fulcrum_height_mm,
            joint_groups=tuple(tuple(j - 1 for j in g.joints) for g in self.groups),
            lock_tension_n=np.array([self.group_of_joint(j).locked_tension_n for j in range(1, self.n_joints + 1)]),
            max_tension_n=np.array([self.group_of_joint(j).max_tension_n for j in range(1, self.n_joints + 1)]),
            base_rotation=rpy_matrix(*self.base_rpy_rad),
            base_position_mm=np.array(self.base_position_mm, dtype=float),
        )


@dataclass(frozen=True)
class SafetyConfig:
    heartbeat_timeout_s: float
    telemetry_timeout_s: float
    connect_timeout_s: float
    release_timeout_s: float
    lock_timeout_s: float
    rotate_timeout_s: float
    free_tension_n: float  # below this measured tension a tendon counts as released
    stop_timeout_s: float = 1.0  # at stop, how long to wait for every node to report PRE_OPERATIONAL
    journal_timeout_s: float = 2.0  # how long a move waits for its in_motion record to be on disk
    overload_safety_factor: float = 1.25  # a declared load must stay this far below a joint's threshold
    tendon_tracking_tolerance_mm: float = 0.5  # measured actuator position vs. command, beyond the lag
    tipping_deadband_n: float = 1.0  # a locked tendon's tension rise above this means a ring is tipping


@dataclass(frozen=True)
class BusConfig:
    bitrate: int
    status_rate_hz: float
    heartbeat_rate_hz: float
    node_watchdog_s: float


# SCHED_FIFO priority of plcd --rt: below the 50 of PREEMPT_RT's threaded interrupt handlers, so
# the CAN interrupt that brings the status frames is never held off by the loop it feeds
DEFAULT_RT_PRIORITY = 40


@dataclass(frozen=True)
class RealtimeConfig:
    priority: int = DEFAULT_RT_PRIORITY  # SCHED_FIFO priority of the loop under plcd --rt (1..99)


@dataclass(frozen=True)
class RobotConfig:
    path: str
    name: str
    control_rate_hz: float
    bus: BusConfig
    safety: SafetyConfig
    chains: tuple[ChainConfig, ...]
    stiffness_presets_n: tuple[tuple[str, float], ...] = ()  # name → lock tension, N (config order)
    realtime: RealtimeConfig = RealtimeConfig()

    @property
    def period_s(self) -> float:
        return 1.0 / self.control_rate_hz

    def chain(self, name: str | None) -> ChainConfig:
        if name is None:
            if len(self.chains) != 1:
                names = ", ".join(c.name for c in self.chains)
                raise ConfigError(f"{self.path}: has {len(self.chains)} chains ({names}): name one with --chain")
            return self.chains[0]
        for c in self.chains:
            if c.name == name:
                return c
        names = ", ".join(c.name for c in self.chains)
        raise ConfigError(f"{self.path}: no chain named {name!r} (chains: {names})")

    @property
    def groups(self) -> tuple[TendonGroupConfig, ...]:
        return tuple(g for c in self.chains for g in c.groups)

    def group(self, name: str) -> TendonGroupConfig:
        for g in self.groups:
            if g.name == name:
                return g
        raise KeyError(name)

    def chain_of_group(self, name: str) -> "ChainConfig":
        for c in self.chains:
            if any(g.name == name for g in c.groups):
                return c
        raise KeyError(name)

    @property
    def node_ids(self) -> tuple[int, ...]:
        return tuple(g.node_id for g in self.groups) + tuple(c.shaft.node_id for c in self.chains)


# ---------------------------------------------------------------------------------------------
# sections

_UNIT_DEFAULTS = {
    # Table I of the paper. E is 100–130 MPa there; 100 reproduces the measured 15 N/mm firmed
    # stiffness of one unit with the paper's (polar) second moment (docs/models.md).
    "spine_outer_diameter_mm": 8.0,
    "spine_inner_diameter_mm": 2.0,
    "youngs_modulus_mpa": 100.0,
    "tendon_radius_mm": 6.0,
    "fulcrum_height_mm": 20.0,
    "tooth_height_mm": 1.0,
    "tooth_radius_mm": 5.0,
    "tooth_friction": 0.2,
    "capture_window_deg": None,  # default: 90 % of half a tooth (16.2° for 10 teeth)
}


def _length(r: Reader, key: str) -> float:
    return r.number(key, _UNIT_DEFAULTS[key], lo=MIN_LENGTH_MM, hi=MAX_LENGTH_MM)


def _read_unit(r: Reader, defaults: dict[str, Any]) -> UnitConfig:
    merged = dict(defaults)
    merged.update(r.data)
    r.data = merged
    u = UnitConfig(
        length_mm=r.number("length_mm", lo=MIN_LENGTH_MM, hi=MAX_LENGTH_MM),
        beta_rad=math.radians(r.number("beta_deg", lo=0, hi=90, hi_open=True)),
        teeth=r.integer("teeth", lo=2, hi=360),
        spine_outer_diameter_mm=_length(r, "spine_outer_diameter_mm"),
        spine_inner_diameter_mm=r.number("spine_inner_diameter_mm", _UNIT_DEFAULTS["spine_inner_diameter_mm"], lo=0,
                                         hi=MAX_LENGTH_MM),
        youngs_modulus_mpa=r.number("youngs_modulus_mpa", _UNIT_DEFAULTS["youngs_modulus_mpa"], lo=0.01,
                                    hi=MAX_MODULUS_MPA),
        tendon_radius_mm=_length(r, "tendon_radius_mm"),
        fulcrum_height_mm=_length(r, "fulcrum_height_mm"),
        tooth_height_mm=r.number("tooth_height_mm", _UNIT_DEFAULTS["tooth_height_mm"], lo=0.01, hi=10),
        tooth_radius_mm=r.number("tooth_radius_mm", _UNIT_DEFAULTS["tooth_radius_mm"], lo=0.1, hi=MAX_LENGTH_MM),
        tooth_friction=r.number("tooth_friction", _UNIT_DEFAULTS["tooth_friction"], lo=0, hi=1, hi_open=True),
    )
    half_tooth_deg = 180.0 / u.teeth
    if r.data.get("capture_window_deg") is None:
        r.used.add("capture_window_deg")
        capture_deg = 0.9 * half_tooth_deg
    else:
        capture_deg = r.number("capture_window_deg", lo=0, lo_open=True, hi=half_tooth_deg)
    u = dataclasses.replace(u, capture_window_rad=math.radians(capture_deg))
    flank = flank_slope(u.teeth, u.tooth_radius_mm, u.tooth_height_mm)
    if u.tooth_friction * flank >= 1.0:
        r.fail(f"with flanks at {math.degrees(math.atan(flank)):.1f}° (teeth {u.teeth}, tooth_radius_mm "
               f"{_fmt(u.tooth_radius_mm)}, tooth_height_mm {_fmt(u.tooth_height_mm)}) the teeth would self-lock: "
               f"no torque could make them slip, which no real ring does", "tooth_friction")
    if u.spine_inner_diameter_mm >= u.spine_outer_diameter_mm:
        r.fail(f"must be less than spine_outer_diameter_mm ({_fmt(u.spine_outer_diameter_mm)}), "
               f"got {_fmt(u.spine_inner_diameter_mm)}", "spine_inner_diameter_mm")
    r.finish()
    return u


def _read_group(r: Reader, chain: str, n_joints: int) -> TendonGroupConfig:
    name = r.name("name")
    joints_raw = r.sequence("joints")
    if not joints_raw:
        r.fail("must name at least one joint", "joints")
    joints = []
    for i, j in enumerate(joints_raw):
        if isinstance(j, bool) or not isinstance(j, int):
            r.fail(f"must be a joint number, got {describe(j)}", f"joints[{i}]")
        if not 1 <= j <= n_joints:
            r.fail(f"names joint {format_int(j)}, but chain {chain!r} has joints 1..{n_joints}", f"joints[{i}]")
        if j in joints:
            r.fail(f"names joint {j} twice", f"joints[{i}]")
        joints.append(j)
    g = TendonGroupConfig(
        name=name,
        chain=chain,
        joints=tuple(joints),
        node_id=r.integer("node_id", lo=1, hi=127),
        released_position_mm=r.number("released_position_mm", lo=TENDON_TRAVEL_MM[0], hi=TENDON_TRAVEL_MM[1]),
        locked_position_mm=r.number("locked_position_mm", lo=TENDON_TRAVEL_MM[0], hi=TENDON_TRAVEL_MM[1]),
        slack_position_mm=r.number("slack_position_mm", lo=TENDON_TRAVEL_MM[0], hi=TENDON_TRAVEL_MM[1]),
        stiffness_n_per_mm=r.number("stiffness_n_per_mm", lo=0.01, hi=MAX_TENDON_STIFFNESS_N_PER_MM),
        engage_tension_n=r.number("engage_tension_n", lo=MIN_TENSION_N, hi=_MAX_TENSION_N),
        lock_tension_min_n=r.number("lock_tension_min_n", lo=MIN_TENSION_N, hi=_MAX_TENSION_N),
        max_tension_n=r.number("max_tension_n", lo=0, lo_open=True, hi=_MAX_TENSION_N),
        # the node's own limit is NODE_SPEED_MARGIN × this, and must stay within what it accepts
        max_speed_mm_s=r.number("max_speed_mm_s", lo=MIN_SPEED_MM_S,
                                hi=_MAX_TENDON_SPEED_MM_S),
        max_accel_mm_s2=r.number("max_accel_mm_s2", lo=1, hi=MAX_ACCEL_MM_S2),
        max_jerk_mm_s3=r.number("max_jerk_mm_s3", lo=1, hi=MAX_JERK_MM_S3),
    )
    r.finish()
    if g.released_position_mm > g.slack_position_mm:
        r.fail(f"must be at or below slack_position_mm ({_fmt(g.slack_position_mm)}) so the tendon goes slack, "
               f"got {_fmt(g.released_position_mm)}", "released_position_mm")
    locked_tension = g.stiffness_n_per_mm * (g.locked_position_mm - g.slack_position_mm)
    if locked_tension > g.max_tension_n:
        r.fail(f"gives {_fmt(locked_tension)} N of tension, above max_tension_n {_fmt(g.max_tension_n)}",
               "locked_position_mm")
    if locked_tension < g.lock_tension_min_n:
        r.fail(f"gives {_fmt(locked_tension)} N of tension, below lock_tension_min_n {_fmt(g.lock_tension_min_n)}",
               "locked_position_mm")
    if g.lock_tension_min_n < g.engage_tension_n:
        r.fail(f"must be at least engage_tension_n ({_fmt(g.engage_tension_n)}), got {_fmt(g.lock_tension_min_n)}",
               "lock_tension_min_n")
    return g


def _read_shaft(r: Reader) -> ShaftConfig:
    s = ShaftConfig(
        node_id=r.integer("node_id", lo=1, hi=127),
        # the node's own limit is 1.5× this, and ShaftStatus carries up to 20 rad/s
        max_speed_rad_s=math.radians(r.number("max_speed_deg_s", lo=MIN_SPEED_DEG_S, hi=720)),
        max_accel_rad_s2=math.radians(r.number("max_accel_deg_s2", lo=1, hi=MAX_ACCEL_DEG_S2)),
        max_jerk_rad_s3=math.radians(r.number("max_jerk_deg_s3", lo=1, hi=MAX_JERK_DEG_S3)),
        torque_limit_nmm=r.number("torque_limit_nmm", lo=0, lo_open=True,
                                  hi=NODE_HARD_LIMITS[(NodeKind.SHAFT, ParamId.TORQUE_LIMIT)]),
        position_tolerance_rad=math.radians(r.number("position_tolerance_deg", 0.5, lo=0, lo_open=True, hi=10)),
        torsional_stiffness_nmm_per_rad=r.number("torsional_stiffness_nmm_per_rad", 2000.0, lo=1,
                                                 hi=MAX_TORSIONAL_STIFFNESS_NMM_PER_RAD),
        friction_nmm=r.number("friction_nmm", 20.0, lo=0),
        stall_time_s=r.number("stall_time_s", 0.2, lo=0, lo_open=True, hi=10),
    )
    r.finish()
    lag_rad = s.friction_nmm / s.torsional_stiffness_nmm_per_rad
    if s.friction_nmm >= s.torque_limit_nmm:
        r.fail(f"must be below torque_limit_nmm ({_fmt(s.torque_limit_nmm)}) or no joint could ever turn, "
               f"got {_fmt(s.friction_nmm)}", "friction_nmm")
    if lag_rad > math.radians(5.0):
        r.fail(f"with friction_nmm {_fmt(s.friction_nmm)} the shaft winds up {math.degrees(lag_rad):.1f}° "
               f"before a joint turns; more than 5° would defeat dead reckoning", "torsional_stiffness_nmm_per_rad")
    return s


def _read_chain(r: Reader) -> ChainConfig:
    name = r.name("name")
    defaults: dict[str, Any] = {}
    if r.has("unit_defaults"):
        dr = r.child("unit_defaults")
        allowed = {"length_mm", "beta_deg", "teeth", *_UNIT_DEFAULTS}
        for k in dr.data:
            if k not in allowed:
                dr.fail(f"unknown key {short_repr(k)} (known here: {', '.join(sorted(allowed))})")
        defaults = dict(dr.data)
    units_raw = r.sequence("units")
    if not units_raw:
        r.fail("must list at least one unit", "units")
    if len(units_raw) > MAX_UNITS:
        r.fail(f"must list at most {MAX_UNITS} units, got {len(units_raw)}", "units")
    units = []
    for i, u in enumerate(units_raw):
        if u is None:
            u = {}
        units.append(_read_unit(r.item("units", i, u), defaults))
    teeth = {u.teeth for u in units}
    if len(teeth) != 1:
        r.fail(f"all units of a chain must have the same number of teeth, got {sorted(teeth)}", "units")
    for key in ("spine_outer_diameter_mm", "spine_inner_diameter_mm", "youngs_modulus_mpa", "tendon_radius_mm",
                "fulcrum_height_mm"):
        values = sorted({getattr(u, key) for u in units})
        if len(values) != 1:  # the stiffness model takes one value per chain: say so, do not average
            r.fail(f"{key} must be the same for every unit of a chain (set it in unit_defaults), "
                   f"got {', '.join(_fmt(v) for v in values)}", "units")
    n = len(units)
    tool = r.vec3("tool_mm", [0.0, 0.0, 0.0], bound=MAX_TOOL_MM)
    base_p, base_rpy = (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)
    if r.has("base"):
        br = r.child("base")
        base_p = br.vec3("position_mm", [0.0, 0.0, 0.0], bound=MAX_TOOL_MM)
        base_rpy = tuple(math.radians(a) for a in br.vec3("rpy_deg", [0.0, 0.0, 0.0], bound=360.0))
        br.finish()
    else:
        r.used.add("base")
    shaft = _read_shaft(r.child("shaft"))
    groups_raw = r.sequence("tendon_groups")
    groups = [_read_group(r.item("tendon_groups", i, g), name, n) for i, g in enumerate(groups_raw)]
    owner: dict[int, str] = {}
    for i, g in enumerate(groups):
        for j in g.joints:
            if j in owner:
                r.fail(f"joint {j} is already served by tendon group {owner[j]!r}", f"tendon_groups[{i}].joints")
            owner[j] = g.name
    missing = [j for j in range(1, n + 1) if j not in owner]
    if missing:
        r.fail(f"joints {missing} are served by no tendon group", "tendon_groups")
    names = [g.name for g in groups]
    for i, nm in enumerate(names):
        if names.index(nm) != i:
            r.fail(f"tendon group name {nm!r} is used twice", f"tendon_groups[{i}].name")
    q0 = r.numbers("initial_q_deg", [0.0] * n, length=n, lo=-360, hi=360, what=f"{n} numbers, one per joint")
    tooth_deg = 360.0 / units[0].teeth
    for i, q in enumerate(q0):
        k = q / tooth_deg
        if abs(k - round(k)) > 1e-9:
            r.fail(f"must be a multiple of {_fmt(tooth_deg)}° (a tooth), got {_fmt(q)}", f"initial_q_deg[{i}]")
    r.finish()
    s = shaft
    lag_rad = s.friction_nmm / s.torsional_stiffness_nmm_per_rad
    tooth_rad = 2.0 * math.pi / units[0].teeth
    if lag_rad + s.position_tolerance_rad >= 0.25 * tooth_rad:
        # dead reckoning counts the motor; the joint lags it by the twist friction needs. Past a
        # quarter tooth a relock could cam onto the neighbouring tooth unnoticed
        r.fail(f"the free joint lags the motor {math.degrees(lag_rad):.2f}° (friction_nmm / "
               f"torsional_stiffness_nmm_per_rad) plus position_tolerance_deg {math.degrees(s.position_tolerance_rad):g}°: "
               f"must stay under a quarter tooth ({math.degrees(tooth_rad) / 4:g}°)", "shaft")
    return ChainConfig(
        name=name,
        units=tuple(units),
        tool_mm=tool,
        shaft=shaft,
        groups=tuple(groups),
        initial_q_rad=tuple(math.radians(q) for q in q0),
        base_position_mm=base_p,
        base_rpy_rad=base_rpy,  # type: ignore[arg-type]
    )


def _read_safety(r: Reader) -> SafetyConfig:
    s = SafetyConfig(
        heartbeat_timeout_s=r.number("heartbeat_timeout_s", 0.35, lo=0, lo_open=True, hi=10),
        telemetry_timeout_s=r.number("telemetry_timeout_s", 0.05, lo=0, lo_open=True, hi=10),
        connect_timeout_s=r.number("connect_timeout_s", 2.0, lo=0, lo_open=True, hi=60),
        release_timeout_s=r.number("release_timeout_s", 2.0, lo=0, lo_open=True, hi=60),
        lock_timeout_s=r.number("lock_timeout_s", 2.0, lo=0, lo_open=True, hi=60),
        rotate_timeout_s=r.number("rotate_timeout_s", 10.0, lo=0, lo_open=True, hi=600),
        free_tension_n=r.number("free_tension_n", 0.5, lo=MIN_TENSION_N, hi=_MAX_TENSION_N),
        stop_timeout_s=r.number("stop_timeout_s", 1.0, lo=0, lo_open=True, hi=60),
        journal_timeout_s=r.number("journal_timeout_s", 2.0, lo=0, lo_open=True, hi=60),
        overload_safety_factor=r.number("overload_safety_factor", 1.25, lo=1, hi=10),
        tendon_tracking_tolerance_mm=r.number("tendon_tracking_tolerance_mm", 0.5, lo=0, lo_open=True, hi=10),
        tipping_deadband_n=r.number("tipping_deadband_n", 1.0, lo=0, lo_open=True, hi=50),
    )
    r.finish()
    return s


def _read_bus(r: Reader) -> BusConfig:
    b = BusConfig(
        bitrate=r.integer("bitrate", 1_000_000, lo=10_000, hi=1_000_000),
        status_rate_hz=r.number("status_rate_hz", lo=1, hi=2000),
        heartbeat_rate_hz=r.number("heartbeat_rate_hz", 10.0, lo=1, hi=100),
        node_watchdog_s=r.number("node_watchdog_s", 0.1, lo=0.001, hi=10),
    )
    r.finish()
    return b


def _read_realtime(r: Reader) -> RealtimeConfig:
    rt = RealtimeConfig(priority=r.integer("priority", DEFAULT_RT_PRIORITY, lo=1, hi=99))
    r.finish()
    return rt


def parse_config(data: Any, path: str = "<config>") -> RobotConfig:
    r = Reader(path, "", data)
    name = r.name("name")
    rate = r.number("control_rate_hz", lo=10, hi=2000)
    bus = _read_bus(r.child("bus"))
    safety = _read_safety(r.child("safety", {}))
    chains_raw = r.sequence("chains")
    if not chains_raw:
        r.fail("must list at least one chain", "chains")
    chains = [_read_chain(r.item("chains", i, c)) for i, c in enumerate(chains_raw)]
    presets = _read_presets(r, chains)
    realtime = _read_realtime(r.child("realtime", {}))
    r.finish()
    seen_chain: dict[str, int] = {}
    for i, c in enumerate(chains):
        if c.name in seen_chain:
            r.fail(f"chain name {c.name!r} is used twice", f"chains[{i}].name")
        seen_chain[c.name] = i
    _check_node_ids(r, chains)
    if safety.telemetry_timeout_s < 2.0 / bus.status_rate_hz:
        r.fail(f"must be at least two status periods ({_fmt(2.0 / bus.status_rate_hz)} s at "
               f"bus.status_rate_hz {_fmt(bus.status_rate_hz)}), got {_fmt(safety.telemetry_timeout_s)}",
               "safety.telemetry_timeout_s")
    if safety.heartbeat_timeout_s < 2.0 / bus.heartbeat_rate_hz:
        r.fail(f"must be at least two heartbeat periods ({_fmt(2.0 / bus.heartbeat_rate_hz)} s), "
               f"got {_fmt(safety.heartbeat_timeout_s)}", "safety.heartbeat_timeout_s")
    if bus.node_watchdog_s < 3.0 / rate:
        r.fail(f"must be at least three control periods ({_fmt(3.0 / rate)} s at {_fmt(rate)} Hz), "
               f"got {_fmt(bus.node_watchdog_s)}", "bus.node_watchdog_s")
    return RobotConfig(path=path, name=name, control_rate_hz=rate, bus=bus, safety=safety, chains=tuple(chains),
                       stiffness_presets_n=presets, realtime=realtime)


RESERVED_TENSIONS = ("slack", "auto")  # tension_n words a task may use besides preset names


def _read_presets(r: _Reader, chains: list[ChainConfig]) -> tuple[tuple[str, float], ...]:
    """Named lock tensions a task can ask for (``stiffness: {tension_n: firm}``); each must suit
    every tendon group of the robot: at or above its engage tension, at or below its maximum."""
    if not r.has("stiffness_presets_n"):
        r.used.add("stiffness_presets_n")
        return ()
    pr = r.child("stiffness_presets_n")
    groups = [g for c in chains for g in c.groups]
    lo = max(g.engage_tension_n for g in groups)
    hi = min(g.max_tension_n for g in groups)
    out = []
    for name in list(pr.data):
        if not isinstance(name, str) or not name.isidentifier() or name in RESERVED_TENSIONS:
            pr.fail(f"preset names must be words other than {' and '.join(RESERVED_TENSIONS)}, got {name!r}")
        out.append((name, pr.number(name, lo=lo, hi=hi)))
    pr.finish()
    return tuple(out)


def _check_node_ids(r: Reader, chains: list[ChainConfig]) -> None:
    owner: dict[int, str] = {}

    def claim(node_id: int, where: str) -> None:
        if node_id in owner:
            r.fail(f"node id {node_id} is already used by {owner[node_id]}", where)
        owner[node_id] = where

    for ci, c in enumerate(chains):
        for gi, g in enumerate(c.groups):
            claim(g.node_id, f"chains[{ci}].tendon_groups[{gi}].node_id")
        claim(c.shaft.node_id, f"chains[{ci}].shaft.node_id")


def load_config(path: str | Path, check_budget: bool = True) -> RobotConfig:
    """Read, validate and (unless told not to) check the bus budget: a config whose frames would
    take more than half the bitrate at its control rate is refused (plc busload explains why)."""
    return load_config_with_text(path, check_budget)[0]


def load_config_with_text(path: str | Path, check_budget: bool = True) -> tuple[RobotConfig, str]:
    """``load_config``, and the text it was read from (what plcd's other processes parse, so all
    of them run the same config even if the file changes meanwhile)."""
    data = read_regular_file(path)
    cfg = parse_config(parse_yaml_bytes(data, str(path)), str(path))
    if check_budget:
        check_bus_budget(cfg)
    return cfg, data.decode("utf-8")
