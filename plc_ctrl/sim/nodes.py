"""Simulated firmware nodes: the node state machine the real firmware must have.

BOOT → PRE_OPERATIONAL on power-up; ENABLE → OPERATIONAL; a latched fault → FAULT until
CLEAR_FAULTS (→ PRE_OPERATIONAL). The watchdog runs only in OPERATIONAL and is fed only by a
valid setpoint for this node; expiry holds the actuator and latches WATCHDOG. An e-stop frame
holds at once and latches ESTOP, without the host.
"""

from __future__ import annotations

import abc
import math

from firmware_protocol import (
    NODE_HARD_LIMITS,
    PROTOCOL_VERSION,
    TENDON_TRAVEL_MM,
    IdentifyReason,
    ParamId,
    ParamOp,
    ParamStatus,
    dbc_hash_u32,
    Command,
    Decoded,
    Fault,
    Frame,
    Mode,
    NodeKind,
    NodeState,
    encode,
)

from plc_ctrl.control.setpoint_frames import SetpointFrames

_EPS_S = 1e-9
MAX_SHAFT_SETPOINT_JUMP_RAD = 0.5
# TENSION mode: actuator velocity per newton of tension error. On a tendon of stiffness k the loop
# is first order with time constant 1 / (gain·k): 25 ms at 20 N/mm, 33 ms at 15 N/mm, so a step
# settles (2 %) in about 0.1-0.15 s. Per control step the error shrinks by the factor
# 1 - gain·k·dt: 0.84 at 20 N/mm and 250 Hz, 0.94 at 15 N/mm and 500 Hz, so the tension approaches
# the target from one side, never overshooting it (which needs gain·k·dt > 1; unstable beyond 2).
TENSION_GAIN_MM_S_PER_N = 2.0


class _Periodic:
    """Fires at k·period on the node's clock, without float drift."""

    def __init__(self, rate_hz: float, first_s: float = 0.0):
        self.period_s = 1.0 / rate_hz
        self.first_s = first_s
        self.count = 0

    def due(self, now_s: float) -> bool:
        if now_s + _EPS_S >= self.first_s + self.count * self.period_s:
            # skip missed periods rather than bursting
            while now_s + _EPS_S >= self.first_s + self.count * self.period_s:
                self.count += 1
            return True
        return False


class SimNode(abc.ABC):
    kind: NodeKind
    SETPOINT_MODES: tuple[Mode, ...] = (Mode.HOLD, Mode.POSITION)  # any other mode is a BAD_SETPOINT

    def __init__(self, node_id: int, *, heartbeat_rate_hz: float, status_rate_hz: float, watchdog_s: float,
                 protocol_version: tuple[int, int] = PROTOCOL_VERSION):
        self.node_id = node_id
        self.state = NodeState.BOOT
        self.faults = Fault.NONE
        self.protocol_version = protocol_version
        self.watchdog_s = watchdog_s
        self._heartbeat = _Periodic(heartbeat_rate_hz)
        self._status = _Periodic(status_rate_hz)
        self._hb_counter = 0
        self._status_counter = 0
        self._last_setpoint_s: float | None = None
        self.dbc_hash = dbc_hash_u32()
        self._outbox: list[Frame] = []  # event-driven answers (identify, parameters), sent next tick
        self.silenced = False  # fault injection: the node sends nothing
        self.sensor_offset: dict[str, float] = {}  # fault injection: added to reported signals
        self.setpoints_seen = 0
        self._last_setpoint_counter: int | None = None
        self._status_frames = SetpointFrames()  # a still node's status differs only in its counter

    # -- host → node ---------------------------------------------------------------------
    def on_frame(self, msg: Decoded, now_s: float) -> None:
        if msg.name == "EStop":
            self.latch(Fault.ESTOP)
        elif msg.name == "NodeCommand":
            self._on_command(int(msg.signals["command"]), now_s)
        elif msg.name == "ParamRequest":
            self._on_param(msg.signals)
        else:
            self._on_message(msg, now_s)

    # -- parameters: the limits the node enforces itself ---------------------------------
    HARD_LIMITS: dict[ParamId, float] = {}  # per kind: the largest value a write may set

    def params(self) -> dict[ParamId, float]:  # overridden
        return {ParamId.WATCHDOG_TIMEOUT: self.watchdog_s}

    def set_param(self, pid: ParamId, value: float) -> None:  # overridden
        if pid == ParamId.WATCHDOG_TIMEOUT:
            self.watchdog_s = value

    def _on_param(self, sig: dict) -> None:
        pid_raw, op, seq = int(sig["param_id"]), int(sig["op"]), int(sig["seq"])
        current = self.params()
        try:
            pid = ParamId(pid_raw)
        except ValueError:
            pid = None
        if pid is None or pid not in current:
            status, value = ParamStatus.UNKNOWN_PARAM, 0.0
        elif op == ParamOp.READ:
            status, value = ParamStatus.OK, current[pid]
        elif op != ParamOp.WRITE:
            status, value = ParamStatus.BAD_OP, current[pid]
        elif self.state != NodeState.PRE_OPERATIONAL:
            status, value = ParamStatus.DENIED, current[pid]
        else:
            v = float(sig["value"])
            if not 0.0 < v <= self.HARD_LIMITS[pid]:
                status = ParamStatus.OUT_OF_RANGE
            else:
                self.set_param(pid, v)
                status = ParamStatus.OK
            value = self.params()[pid]
        self._outbox.append(encode("ParamResponse", self.node_id, param_id=pid_raw, status=int(status), seq=seq,
                                   value=round(value, 3)))

    def _identify_frame(self, reason: IdentifyReason) -> Frame:
        return encode("Identify", self.node_id, protocol_major=self.protocol_version[0],
                      protocol_minor=self.protocol_version[1], node_kind=int(self.kind), dbc_hash=self.dbc_hash,
                      reason=int(reason))

    def _on_command(self, command: int, now_s: float) -> None:
        if command == Command.ENABLE and self.state == NodeState.PRE_OPERATIONAL:
            self.hold()
            self.state = NodeState.OPERATIONAL
            self._last_setpoint_s = now_s
            self._last_setpoint_counter = None
        elif command == Command.DISABLE and self.state == NodeState.OPERATIONAL:
            self.hold()
            self.state = NodeState.PRE_OPERATIONAL
        elif command == Command.CLEAR_FAULTS and self.state == NodeState.FAULT:
            self.faults = Fault.NONE
            self.hold()
            self.state = NodeState.PRE_OPERATIONAL
        elif command == Command.IDENTIFY:
            self._outbox.append(self._identify_frame(IdentifyReason.REQUEST))

    def _on_message(self, msg: Decoded, now_s: float) -> None:  # overridden
        pass

    def status_due(self, now_s: float) -> bool:
        """Whether this tick's ``tick`` will send a status frame (without consuming it)."""
        p = self._status
        return now_s + _EPS_S >= p.first_s + p.count * p.period_s

    def reading(self, signal: str, value: float) -> float:
        return value + self.sensor_offset.get(signal, 0.0)

    def accept_setpoint(self, now_s: float, mode: int, counter: int) -> bool:
        """Whether a setpoint may act now; feeds the watchdog only when it may.

        Only OPERATIONAL accepts; a mode not in SETPOINT_MODES is a BAD_SETPOINT; a frame
        whose rolling counter did not advance (a repeat, a stale copy) is ignored and does not
        feed the watchdog."""
        if self.state != NodeState.OPERATIONAL:
            return False
        if mode not in self.SETPOINT_MODES:
            self.latch(Fault.BAD_SETPOINT)
            return False
        if (self._last_setpoint_counter is not None
                and not 1 <= (counter - self._last_setpoint_counter) & 0xFF <= 127):
            return False  # not newer than the last one: a repeat, or a late copy of an old frame
        if self._last_setpoint_s is not None and now_s - self._last_setpoint_s > self.watchdog_s + _EPS_S:
            self.latch(Fault.WATCHDOG)  # it ran out before this one came: too late to feed it
            return False
        self._last_setpoint_counter = counter
        self._last_setpoint_s = now_s
        self.setpoints_seen += 1
        return True

    def latch(self, fault: Fault) -> None:
        self.faults |= fault
        self.hold()
        self.state = NodeState.FAULT

    def hold(self) -> None:  # overridden: stop where you are
        pass

    # -- node → host ---------------------------------------------------------------------
    def tick(self, now_s: float) -> list[Frame]:
        if self.state == NodeState.BOOT:
            out = [self._identify_frame(IdentifyReason.BOOT), self._heartbeat_frame()]
            self.state = NodeState.PRE_OPERATIONAL
            self._heartbeat.due(now_s)
            return [] if self.silenced else out
        if (self.state == NodeState.OPERATIONAL and self._last_setpoint_s is not None
                and now_s - self._last_setpoint_s > self.watchdog_s + _EPS_S):
            self.latch(Fault.WATCHDOG)
        out, self._outbox = self._outbox, []
        if self._status.due(now_s):
            out.append(self._status_frame())
            self._status_counter = (self._status_counter + 1) & 0xFF
        if self._heartbeat.due(now_s):
            out.append(self._heartbeat_frame())
        return [] if self.silenced else out

    def _heartbeat_frame(self) -> Frame:
        f = encode("Heartbeat", self.node_id, state=int(self.state), fault_bits=int(self.faults),
                   protocol_major=self.protocol_version[0], protocol_minor=self.protocol_version[1],
                   node_kind=int(self.kind), counter=self._hb_counter)
        self._hb_counter = (self._hb_counter + 1) & 0xFF
        return f

    @abc.abstractmethod
    def _status_frame(self) -> Frame:
        """This node's periodic status frame."""

    STATUS: str  # the status message's name

    def _status_from(self, values: tuple, signals: tuple[str, ...]) -> Frame:
        """The status frame of these values (in the order of ``signals``) and the counter now;
        from memory when the last one had the same values."""
        f = self._status_frames.again(self.node_id, values, self._status_counter)
        if f is None:
            f = encode(self.STATUS, self.node_id, counter=self._status_counter, **dict(zip(signals, values)))
            self._status_frames.remember(self.node_id, values, f)
        return f


class TendonNode(SimNode):
    """Linear actuator with a load cell; the plant sets ``tension_n`` (the true tension).

    POSITION drives to ``target_mm``. TENSION regulates the load cell's reading (bias and spikes
    included: a lying sensor fools the node too) to ``tension_target_n`` with velocity
    ``TENSION_GAIN_MM_S_PER_N`` × error, at most MAX_SPEED, never beyond ``target_mm`` (the
    setpoint's position_mm, the regulation's travel limit). ``hold()`` freezes the actuator and
    leaves TENSION mode.
    """

    kind = NodeKind.TENDON
    STATUS = "TendonStatus"
    SETPOINT_MODES = (Mode.HOLD, Mode.POSITION, Mode.TENSION)
    HARD_LIMITS = {p: v for (k, p), v in NODE_HARD_LIMITS.items() if k == NodeKind.TENDON}

    def params(self) -> dict[ParamId, float]:
        return {ParamId.MAX_TENSION: self.max_tension_n, ParamId.MAX_SPEED: self.max_speed_mm_s,
                ParamId.WATCHDOG_TIMEOUT: self.watchdog_s}

    def set_param(self, pid: ParamId, value: float) -> None:
        if pid == ParamId.MAX_TENSION:
            self.max_tension_n = value
        elif pid == ParamId.MAX_SPEED:
            self.max_speed_mm_s = value
        else:
            super().set_param(pid, value)

    def __init__(self, node_id: int, *, position_mm: float, max_speed_mm_s: float, max_tension_n: float,
                 travel_mm: tuple[float, float] = TENDON_TRAVEL_MM, **kw):
        super().__init__(node_id, **kw)
        self.position_mm = float(position_mm)
        self.target_mm = float(position_mm)
        self.velocity_mm_s = 0.0
        self.max_speed_mm_s = max_speed_mm_s
        self.max_tension_n = max_tension_n
        self.travel_mm = travel_mm
        self.tension_n = 0.0
        self.mode = Mode.HOLD
        self.tension_target_n = 0.0
        self.stuck = False  # fault injection: the actuator does not move

    def _setpoint_in_range(self, position_mm: float, mode: int, tension_n: float) -> bool:
        if not self.travel_mm[0] <= position_mm <= self.travel_mm[1]:
            return False
        return mode != Mode.TENSION or (math.isfinite(tension_n) and 0.0 <= tension_n <= self.max_tension_n)

    def _on_message(self, msg: Decoded, now_s: float) -> None:
        if msg.name != "TendonSetpoint":
            return
        sig = msg.signals
        pos, mode, tension = float(sig["position_mm"]), int(sig["mode"]), float(sig["tension_n"])
        if not self._setpoint_in_range(pos, mode, tension):
            if self.state == NodeState.OPERATIONAL:
                self.latch(Fault.BAD_SETPOINT)
            return
        if not self.accept_setpoint(now_s, mode, int(sig["counter"])):
            return
        if mode == Mode.HOLD:
            self.hold()
            return
        self.mode = Mode(mode)
        self.target_mm = pos
        self.tension_target_n = tension if mode == Mode.TENSION else 0.0

    def hold(self) -> None:
        self.target_mm = self.position_mm
        self.mode = Mode.HOLD
        self.tension_target_n = 0.0

    def measured_tension_n(self) -> float:
        """What the load cell reads: the true tension plus any injected bias or spike."""
        return max(0.0, self.reading("tension_n", self.tension_n))

    def _tension_step_mm(self, dt_s: float) -> float:
        """The step the tension loop asks for, from the last plant step's tension, kept within
        the travel and short of the setpoint's position limit."""
        error_n = self.tension_target_n - self.measured_tension_n()
        wanted = self.position_mm + TENSION_GAIN_MM_S_PER_N * error_n * dt_s
        limit = min(self.target_mm, self.travel_mm[1])
        return max(self.travel_mm[0], min(limit, wanted)) - self.position_mm

    def move(self, dt_s: float) -> None:
        if self.stuck or dt_s <= 0:
            self.velocity_mm_s = 0.0
            return
        wanted = self._tension_step_mm(dt_s) if self.mode == Mode.TENSION else self.target_mm - self.position_mm
        step = max(-self.max_speed_mm_s * dt_s, min(self.max_speed_mm_s * dt_s, wanted))
        self.position_mm += step
        self.velocity_mm_s = step / dt_s

    def check_limits(self) -> None:
        if self.tension_n > self.max_tension_n and not self.faults & Fault.OVER_TENSION:
            self.latch(Fault.OVER_TENSION)

    def _status_frame(self) -> Frame:
        values = (max(-8388.608, min(8388.607, round(self.reading("position_mm", self.position_mm), 3))),
                  max(-327.68, min(327.67, round(self.velocity_mm_s, 2))),
                  min(655.35, round(self.measured_tension_n(), 2)))
        return self._status_from(values, ("position_mm", "velocity_mm_s", "tension_n"))


class ShaftNode(SimNode):
    """Rotary motor at the chain's base; the plant decides whether the shaft can turn.

    In TORQUE_LIMITED mode (driving a screw) the drive's torque is capped at the setpoint's
    ``torque_limit_nmm`` (never above the TORQUE_LIMIT parameter), and holding there short of the
    target is not a stall: the screw has seated."""

    kind = NodeKind.SHAFT
    STATUS = "ShaftStatus"
    SETPOINT_MODES = (Mode.HOLD, Mode.POSITION, Mode.TORQUE_LIMITED)
    HARD_LIMITS = {p: v for (k, p), v in NODE_HARD_LIMITS.items() if k == NodeKind.SHAFT}

    def params(self) -> dict[ParamId, float]:
        return {ParamId.MAX_SPEED: self.max_speed_rad_s, ParamId.TORQUE_LIMIT: self.torque_limit_nmm,
                ParamId.WATCHDOG_TIMEOUT: self.watchdog_s}

    def set_param(self, pid: ParamId, value: float) -> None:
        if pid == ParamId.MAX_SPEED:
            self.max_speed_rad_s = value
        elif pid == ParamId.TORQUE_LIMIT:
            self.torque_limit_nmm = value
        else:
            super().set_param(pid, value)

    def __init__(self, node_id: int, *, max_speed_rad_s: float, torque_limit_nmm: float, stall_time_s: float = 0.2,
                 **kw):
        super().__init__(node_id, **kw)
        self.stall_time_s = stall_time_s
        self._stalled_for_s = 0.0
        self.angle_rad = 0.0
        self.target_rad = 0.0
        self.max_speed_rad_s = max_speed_rad_s
        self.torque_limit_nmm = torque_limit_nmm
        self.torque_nmm = 0.0
        self.velocity_rad_s = 0.0
        self.stalled = False
        self.drive_limit_nmm: float | None = None  # TORQUE_LIMITED: the setpoint's cap, else None

    @property
    def active_torque_limit_nmm(self) -> float:
        """The torque the drive may reach now."""
        if self.drive_limit_nmm is None:
            return self.torque_limit_nmm
        return min(self.drive_limit_nmm, self.torque_limit_nmm)

    def _on_message(self, msg: Decoded, now_s: float) -> None:
        if msg.name != "ShaftSetpoint":
            return
        angle = float(msg.signals["angle_rad"])
        mode = int(msg.signals["mode"])
        moving = mode in (Mode.POSITION, Mode.TORQUE_LIMITED)
        if self.state == NodeState.OPERATIONAL and moving and abs(angle - self.target_rad) > MAX_SHAFT_SETPOINT_JUMP_RAD:
            self.latch(Fault.BAD_SETPOINT)  # a streamed trajectory never jumps this far in one step
            return  # (a HOLD setpoint's angle commands nothing: the motor may have been back-driven)
        if mode == Mode.TORQUE_LIMITED and self.state == NodeState.OPERATIONAL and not msg.signals["torque_limit_nmm"] > 0:
            self.latch(Fault.BAD_SETPOINT)  # a drive that may give no torque is no command
            return
        if not self.accept_setpoint(now_s, mode, int(msg.signals["counter"])):
            return
        if moving:
            self.target_rad = angle
            self.drive_limit_nmm = float(msg.signals["torque_limit_nmm"]) if mode == Mode.TORQUE_LIMITED else None
        else:
            self.hold()

    def hold(self) -> None:
        self.target_rad = self.angle_rad
        self.drive_limit_nmm = None

    def update_stall(self, stalled: bool, dt_s: float) -> None:
        """Held at the torque limit short of the target for stall_time_s → latch STALL and hold
        (in TORQUE_LIMITED mode that is the point: no stall)."""
        self.stalled = stalled and self.drive_limit_nmm is None
        self._stalled_for_s = self._stalled_for_s + dt_s if self.stalled else 0.0
        if self._stalled_for_s > self.stall_time_s and not self.faults & Fault.STALL:
            self.latch(Fault.STALL)

    def wanted_step_rad(self, dt_s: float) -> float:
        lim = self.max_speed_rad_s * dt_s
        return max(-lim, min(lim, self.target_rad - self.angle_rad))

    def _status_frame(self) -> Frame:
        values = (max(-21474.83648, min(21474.83647, round(self.reading("angle_rad", self.angle_rad), 5))),
                  max(-20.48, min(20.47, round(self.velocity_rad_s, 2))),
                  max(-2048, min(2047, round(self.reading("torque_nmm", self.torque_nmm)))))
        return self._status_from(values, ("angle_rad", "velocity_rad_s", "torque_nmm"))
