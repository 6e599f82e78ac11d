"""The deterministic core: ``Controller.step(now_s, frames_in) -> frames_out``.

It reads no clock, never sleeps and does no I/O: the same config, goals and frames give the same
frames out. Events (for the log and the journal) are collected and drained by the shell.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from firmware_protocol import (
    PROTOCOL_VERSION,
    ParamId,
    ParamOp,
    ParamStatus,
    dbc_hash_u32,
    Command,
    Fault,
    Frame,
    Mode,
    NodeKind,
    NodeState,
    ProtocolError,
    decode,
    encode,
)
from plc_ctrl.config import ChainConfig, RobotConfig, TendonGroupConfig

from . import safety
from .planner import JointMove, PlanError, angle_to_tooth, plan_reconfiguration
from .states import JointModel, RobotModel, make_joint_machine, make_robot_machine
from .trajectory import AxisLimits, Move

_EPS = 1e-9
IDENTIFY_RETRY_S = 0.25
PARAM_TIMEOUT_S = 0.1
PARAM_TRIES = 3
OVERLOAD_MARGIN_N = 3.0  # a locked tendon this far above its locked tension is being stretched
OVERLOAD_MARGIN_FRACTION = 0.1


# ---------------------------------------------------------------------------------------------
# goals


@dataclass(frozen=True)
class Reconfigure:
    chain: str
    q_rad: tuple[float, ...]
    where: str = ""  # e.g. "steps[0]" in the task file, for messages


@dataclass(frozen=True)
class MoveJoint:
    """Move one joint to an angle, the others staying where they are when the goal starts."""

    chain: str
    joint: int  # 1-based
    q_rad: float
    where: str = ""


@dataclass(frozen=True)
class Wait:
    duration_s: float
    where: str = ""


Goal = Reconfigure | MoveJoint | Wait


# ---------------------------------------------------------------------------------------------
# what the host knows of each node


@dataclass
class NodeMonitor:
    node_id: int
    kind: NodeKind
    name: str  # tendon group name or "<chain>.shaft"
    seen: bool = False
    state: NodeState = NodeState.BOOT
    faults: int = 0
    protocol: tuple[int, int] | None = None
    last_heartbeat_s: float = -math.inf
    last_status_s: float = -math.inf
    status: dict[str, float] = field(default_factory=dict)
    status_counter: int | None = None
    counter_gaps: int = 0
    low_tension_samples: int = 0  # consecutive status samples below the engage threshold
    high_tension_samples: int = 0  # consecutive status samples above the maximum
    overload_samples: int = 0  # consecutive status samples well above the locked tension
    overloaded: bool = False
    identify: dict[str, int] | None = None  # the node's Identify: protocol, kind, DBC hash
    cleared_at_start: bool = False
    identify_asked_s: float = -math.inf
    # parameter writes before enabling: (param, value) still to go, the one in flight
    params_todo: list[tuple[ParamId, float]] = field(default_factory=list)
    param_seq: int = 0
    param_sent_s: float = -math.inf
    param_tries: int = 0

    def on_status(self, now_s: float, signals: dict[str, Any]) -> None:
        c = int(signals["counter"])
        if self.status_counter is not None:
            gap = (c - self.status_counter - 1) & 0xFF
            self.counter_gaps += gap
        self.status_counter = c
        self.status = signals
        self.last_status_s = now_s


# ---------------------------------------------------------------------------------------------
# one joint move in phases: release → rotate → lock → verify


class _MovePhase:
    RELEASE = "release"
    ROTATE = "rotate"
    LOCK = "lock"


@dataclass
class _ActiveMove:
    move: JointMove
    phase: str
    phase_start_s: float
    tendon_move: Move | None = None
    shaft_move: Move | None = None
    shaft_start_rad: float = 0.0
    shaft_target_rad: float = 0.0
    joint_start_rad: float = 0.0


class Controller:
    def __init__(self, cfg: RobotConfig, q_rad: dict[str, list[float]] | None = None,
                 clear_node_faults_at_start: bool = False):
        self.cfg = cfg
        self.clear_node_faults_at_start = clear_node_faults_at_start
        self.robot = RobotModel()
        make_robot_machine(self.robot)
        self.joints: dict[tuple[str, int], JointModel] = {}
        for c in cfg.chains:
            for j in range(1, c.n_joints + 1):
                self.joints[(c.name, j)] = JointModel(c.name, j)
        make_joint_machine(list(self.joints.values()))

        self.nodes: dict[int, NodeMonitor] = {}
        self._group_of_node: dict[int, TendonGroupConfig] = {}
        self._chain_of_shaft: dict[int, ChainConfig] = {}
        for c in cfg.chains:
            for g in c.groups:
                self.nodes[g.node_id] = NodeMonitor(g.node_id, NodeKind.TENDON, g.name)
                self._group_of_node[g.node_id] = g
            self.nodes[c.shaft.node_id] = NodeMonitor(c.shaft.node_id, NodeKind.SHAFT, f"{c.name}.shaft")
            self._chain_of_shaft[c.shaft.node_id] = c

        # joint estimate (dead reckoning): radians, on a tooth whenever the joint is locked
        self.q_rad: dict[str, list[float]] = {
            c.name: list(q_rad[c.name]) if q_rad and c.name in q_rad else list(c.initial_q_rad) for c in cfg.chains
        }
        # commanded setpoints, streamed every tick once enabled
        self.tendon_cmd_mm: dict[str, float] = {}
        self.shaft_cmd_rad: dict[str, float] = {}
        self._mode = Mode.POSITION
        self._counter = 0
        self._last_shaft_sent: dict[str, float] = {}
        self._dbc_hash = dbc_hash_u32()
        self._enabling_since_s = 0.0
        self._connecting_since_s = 0.0

        self.goals: list[Goal] = []
        self._goal: Goal | None = None
        self._goal_start_s = 0.0
        self._plan: list[JointMove] = []
        self._active: _ActiveMove | None = None
        self._prepare_moves: dict[str, Move] = {}
        self._phase_start_s = 0.0
        self._stop_requested = False
        self._clear_requested = False
        self._estop_requested = False
        self._pending_commands: list[Frame] = []

        self.fault_reason: str | None = None
        self.goals_done = 0
        self.goals_failed = 0
        self.goals_aborted = 0
        self.stats = {"ticks": 0, "protocol_errors": 0, "unknown_nodes": 0, "clamped_setpoints": 0,
                      "frames_in": 0, "frames_out": 0, "overloads": 0}
        self._events: list[dict[str, Any]] = []
        self._now_s = 0.0

    # -- inputs from the shell (between ticks) --------------------------------------------
    def submit(self, goals: list[Goal]) -> None:
        self.goals.extend(goals)

    def request_stop(self) -> None:
        """Finish the joint move in progress (teeth must mesh on a tooth), drop the rest, stop."""
        self._stop_requested = True

    def request_clear_faults(self) -> None:
        self._clear_requested = True

    def request_estop(self) -> None:
        self._estop_requested = True

    @property
    def state(self) -> str:
        return self.robot.state  # type: ignore[attr-defined]

    @property
    def busy(self) -> bool:
        return bool(self.goals) or self._goal is not None or self._active is not None

    def drain_events(self) -> list[dict[str, Any]]:
        ev, self._events = self._events, []
        return ev

    def joint_history(self) -> dict[str, dict[int, list[str]]]:
        out: dict[str, dict[int, list[str]]] = {}
        for (chain, j), m in self.joints.items():
            out.setdefault(chain, {})[j] = list(m.history)
        return out

    def q_deg(self) -> dict[str, list[float]]:
        return {c: [math.degrees(q) for q in qs] for c, qs in self.q_rad.items()}

    # -- the tick ----------------------------------------------------------------------------
    def step(self, now_s: float, frames_in: list[Frame]) -> list[Frame]:
        self._now_s = now_s
        self.stats["ticks"] += 1
        self.stats["frames_in"] += len(frames_in)
        for f in frames_in:
            self._ingest(f, now_s)
        out: list[Frame] = []
        if self._estop_requested:
            self._estop_requested = False
            out.append(encode("EStop", reason=1))
            self._fault("e-stop requested")
        clear, self._clear_requested = self._clear_requested, False
        if clear and self.state != "FAULT":
            self._event("clear_ignored", level="warning", state=self.state)  # a clear acts on a fault now, not later
            clear = False
        try:
            self._check_nodes(now_s)
            self._update(now_s, clear)
        except Exception as e:  # a bug must hold the robot, not kill the daemon
            self._fault(f"internal error: {type(e).__name__}: {e}")
        out.extend(self._pending_commands)
        self._pending_commands = []
        out.extend(self._setpoint_frames())
        self.stats["frames_out"] += len(out)
        return out

    # -- ingest ------------------------------------------------------------------------------
    def _ingest(self, f: Frame, now_s: float) -> None:
        try:
            msg = decode(f)
        except ProtocolError as e:
            self.stats["protocol_errors"] += 1
            self._event("protocol_error", level="warning", error=str(e), can_id=f.can_id, data=f.data.hex())
            return
        mon = self.nodes.get(msg.node_id)
        if mon is None:
            if msg.node_id != 0:
                self.stats["unknown_nodes"] += 1
            return
        if msg.name == "Heartbeat":
            s = msg.signals
            state = int(s["state"])
            try:
                new_state = NodeState(state)
            except ValueError:  # not a heartbeat we can trust: it does not refresh the node
                self.stats["protocol_errors"] += 1
                self._event("protocol_error", level="warning", error=f"node {mon.node_id} reports unknown state {state}")
                return
            first = not mon.seen
            mon.seen = True
            mon.last_heartbeat_s = now_s
            mon.protocol = (int(s["protocol_major"]), int(s["protocol_minor"]))
            mon.faults = int(s["fault_bits"])
            if first or new_state != mon.state:
                self._event("node_state", node=mon.node_id, name=mon.name, state=new_state.name,
                            faults=_fault_names(mon.faults))
            mon.state = new_state
        elif msg.name == "Identify":
            s = msg.signals
            mon.identify = {k: int(s[k]) for k in ("protocol_major", "protocol_minor", "node_kind", "dbc_hash")}
            self._event("node_identify", node=mon.node_id, name=mon.name,
                        protocol=f"{mon.identify['protocol_major']}.{mon.identify['protocol_minor']}",
                        kind=mon.identify["node_kind"], dbc_hash=f"{mon.identify['dbc_hash']:08x}")
        elif msg.name == "ParamResponse":
            self._on_param_response(mon, msg.signals, now_s)
        elif msg.name in ("TendonStatus", "ShaftStatus"):
            expected = "TendonStatus" if mon.kind == NodeKind.TENDON else "ShaftStatus"
            if msg.name != expected:
                self.stats["protocol_errors"] += 1
                self._event("protocol_error", level="warning",
                            error=f"node {mon.node_id} ({mon.name}) sent {msg.name}, expected {expected}")
                return
            mon.on_status(now_s, msg.signals)
            g = self._group_of_node.get(mon.node_id)
            if g is not None:
                t = float(msg.signals["tension_n"])
                mon.low_tension_samples = mon.low_tension_samples + 1 if t < g.engage_tension_n else 0
                mon.high_tension_samples = mon.high_tension_samples + 1 if t > g.max_tension_n else 0
                over = t > g.locked_tension_n + max(OVERLOAD_MARGIN_N, OVERLOAD_MARGIN_FRACTION * g.locked_tension_n)
                mon.overload_samples = mon.overload_samples + 1 if over else 0
        # frames from other hosts (setpoints, commands) are not ours to act on

    # -- safety ------------------------------------------------------------------------------
    def _check_nodes(self, now_s: float) -> None:
        st = self.state
        if st in ("FAULT", "STOPPED"):
            return
        if st == "CONNECTING":
            for mon in self.nodes.values():
                if mon.seen and mon.protocol and mon.protocol[0] != PROTOCOL_VERSION[0]:
                    self._fault(f"node {mon.node_id} ({mon.name}) speaks protocol {mon.protocol[0]}.{mon.protocol[1]}, "
                                f"this host speaks {PROTOCOL_VERSION[0]}.{PROTOCOL_VERSION[1]}: refusing it")
                    return
                if mon.identify is not None:
                    problem = self._identify_problem(mon)
                    if problem:
                        self._fault(f"node {mon.node_id} ({mon.name}): {problem}: refusing it")
                        return
                elif mon.seen and now_s - mon.identify_asked_s >= IDENTIFY_RETRY_S:
                    # missed its boot Identify (the host started later): ask for one
                    mon.identify_asked_s = now_s
                    self._pending_commands.append(encode("NodeCommand", mon.node_id, command=int(Command.IDENTIFY)))
                if mon.seen and mon.state == NodeState.FAULT and self.clear_node_faults_at_start and not mon.cleared_at_start:
                    # the operator asked for it (plcd --clear-faults): faults latched before we started
                    mon.cleared_at_start = True
                    self._event("clear_faults_at_start", level="warning", node=mon.node_id, name=mon.name,
                                faults=_fault_names(mon.faults))
                    self._pending_commands.append(encode("NodeCommand", mon.node_id, command=int(Command.CLEAR_FAULTS)))
            if now_s - self._connecting_since_s > self.cfg.safety.connect_timeout_s:
                missing = [self._why_not_ready(m) for m in self.nodes.values() if not self._ready_to_enable(m)]
                if missing:
                    self._fault(f"nodes not ready after {self.cfg.safety.connect_timeout_s:g} s: {'; '.join(missing)}")
            return
        sfty = self.cfg.safety
        for mon in self.nodes.values():
            if now_s - mon.last_heartbeat_s > sfty.heartbeat_timeout_s:
                self._fault(f"node {mon.node_id} ({mon.name}): heartbeat late "
                            f"({now_s - mon.last_heartbeat_s:.3f} s > {sfty.heartbeat_timeout_s:g} s)")
                return
            if now_s - mon.last_status_s > sfty.telemetry_timeout_s:
                self._fault(f"node {mon.node_id} ({mon.name}): telemetry stale "
                            f"({now_s - mon.last_status_s:.3f} s > {sfty.telemetry_timeout_s:g} s)")
                return
            if st not in ("CONFIGURING", "ENABLING") and mon.state != NodeState.OPERATIONAL:
                self._fault(f"node {mon.node_id} ({mon.name}) is {mon.state.name}"
                            + (f" with faults {_fault_names(mon.faults)}" if mon.faults else ""))
                return
            if mon.faults and st != "ENABLING":  # a clear takes a heartbeat to show
                self._fault(f"node {mon.node_id} ({mon.name}) reports faults {_fault_names(mon.faults)}")
                return

    def _check_tendons(self) -> None:
        """A locked group whose tension falls below engage (or rises past the maximum) for two
        status samples in a row is a fault: a snapped tendon or an overload. One sample is a spike."""
        for c in self.cfg.chains:
            for g in c.groups:
                mon = self.nodes[g.node_id]
                if mon.high_tension_samples >= 2:
                    self._fault(f"chain {c.name!r} group {g.name!r}: tension {self._tension(g):.1f} N above "
                                f"max_tension_n {g.max_tension_n:g} N")
                    return
                locked = all(self.joints[(c.name, j)].state == "LOCKED" for j in g.joints)  # type: ignore[attr-defined]
                moving_here = self._active is not None and self._active.move.chain == c.name
                if locked and moving_here and mon.overload_samples >= 2:
                    # a ring tipped off its teeth while another joint of the chain is free: two
                    # joints free, and the shaft might turn the wrong one
                    self._fault(f"chain {c.name!r} group {g.name!r}: overloaded while joint "
                                f"{self._active.move.joint} is free (tension {self._tension(g):.1f} N > locked "
                                f"{g.locked_tension_n:g} N)")
                    return
                if locked and mon.overload_samples >= 2 and not mon.overloaded:
                    # the tendon stretches only when a load has tipped a ring open (lever model):
                    # its teeth may have let go, so the estimate of those joints is in doubt
                    mon.overloaded = True
                    self.stats["overloads"] += 1
                    self._event("tendon_overload", level="warning", chain=c.name, group=g.name,
                                joints=list(g.joints), tension_n=round(self._tension(g), 2),
                                locked_tension_n=round(g.locked_tension_n, 2))
                elif mon.overloaded and mon.overload_samples == 0:
                    mon.overloaded = False
                    self._event("tendon_overload_cleared", chain=c.name, group=g.name,
                                tension_n=round(self._tension(g), 2))
                if locked and mon.low_tension_samples >= 2:
                    self._fault(f"chain {c.name!r} group {g.name!r}: lost tension while locked "
                                f"({self._tension(g):.1f} N < engage {g.engage_tension_n:g} N): tendon snapped? "
                                f"joints {list(g.joints)} may be free")
                    return

    def _ready_to_enable(self, mon: NodeMonitor) -> bool:
        return (mon.seen and mon.state == NodeState.PRE_OPERATIONAL and mon.protocol is not None
                and mon.protocol[0] == PROTOCOL_VERSION[0] and bool(mon.status)
                and mon.identify is not None and not self._identify_problem(mon))

    def _why_not_ready(self, mon: NodeMonitor) -> str:
        who = f"node {mon.node_id} ({mon.name})"
        if not mon.seen:
            return f"{who}: no heartbeat"
        if mon.state == NodeState.FAULT:
            return (f"{who} is in FAULT with faults {_fault_names(mon.faults)} from before: check it, "
                    f"then start plcd with --clear-faults")
        if mon.state != NodeState.PRE_OPERATIONAL:
            return f"{who} is {mon.state.name}, not PRE_OPERATIONAL"
        if not mon.status:
            return f"{who}: no status frames"
        if mon.identify is None:
            return f"{who}: no Identify"
        return f"{who}: {self._identify_problem(mon)}"

    def _identify_problem(self, mon: NodeMonitor) -> str:
        ident = mon.identify
        assert ident is not None
        if ident["protocol_major"] != PROTOCOL_VERSION[0]:
            return (f"speaks protocol {ident['protocol_major']}.{ident['protocol_minor']}, this host speaks "
                    f"{PROTOCOL_VERSION[0]}.{PROTOCOL_VERSION[1]}")
        if ident["node_kind"] != int(mon.kind):
            try:
                kind = NodeKind(ident["node_kind"]).name
            except ValueError:
                kind = f"kind {ident['node_kind']}"
            return f"is a {kind} node, the config expects a {mon.kind.name} node"
        if ident["dbc_hash"] != self._dbc_hash:
            return (f"was built from another plc.dbc (hash {ident['dbc_hash']:08x}, host {self._dbc_hash:08x}): "
                    f"regenerate its C with tools/gen_c.py")
        return ""

    # -- parameters: write the limits into every node, read them back -------------------------
    def _start_configure(self, now_s: float) -> None:
        for node_id, limits in safety.node_limits(self.cfg).items():
            mon = self.nodes[node_id]
            mon.params_todo = list(limits)
            mon.param_tries = 0
            self._send_param(mon, now_s)

    def _send_param(self, mon: NodeMonitor, now_s: float) -> None:
        pid, value = mon.params_todo[0]
        mon.param_seq = (mon.param_seq + 1) & 0xFF
        mon.param_sent_s = now_s
        mon.param_tries += 1
        self._pending_commands.append(encode("ParamRequest", mon.node_id, param_id=int(pid), op=int(ParamOp.WRITE),
                                             seq=mon.param_seq, value=value))

    def _on_param_response(self, mon: NodeMonitor, s: dict[str, Any], now_s: float) -> None:
        if self.state != "CONFIGURING" or not mon.params_todo or int(s["seq"]) != mon.param_seq:
            return  # late or stray: the request it answers was already settled
        pid, wanted = mon.params_todo[0]
        status, got = int(s["status"]), float(s["value"])
        if int(s["param_id"]) != int(pid) or status != ParamStatus.OK or abs(got - wanted) > 1.5e-3:
            try:
                status_name = ParamStatus(status).name
            except ValueError:
                status_name = str(status)
            self._fault(f"node {mon.node_id} ({mon.name}): parameter {pid.name}: wrote {wanted:g}, node answered "
                        f"{status_name} with {got:g} in effect")
            return
        mon.params_todo.pop(0)
        mon.param_tries = 0
        if mon.params_todo:
            self._send_param(mon, now_s)

    def _configure_done(self, now_s: float) -> bool:
        pending = False
        for mon in self.nodes.values():
            if not mon.params_todo:
                continue
            pending = True
            if now_s - mon.param_sent_s > PARAM_TIMEOUT_S:
                if mon.param_tries >= PARAM_TRIES:
                    self._fault(f"node {mon.node_id} ({mon.name}): no answer to parameter "
                                f"{mon.params_todo[0][0].name} after {PARAM_TRIES} tries")
                    return False
                self._send_param(mon, now_s)
        return not pending

    def _fault(self, reason: str) -> None:
        if self.state == "FAULT":
            return
        self.fault_reason = reason
        prev = self.state
        self.robot.fault()  # type: ignore[attr-defined]
        self._mode = Mode.HOLD
        self._hold_at_measured()
        if self._goal is not None:
            self.goals_failed += 1
            self._goal = None
        self._event("fault", level="error", reason=reason, previous_state=prev)
        self._abort_goals("fault")  # a fault ends the task: after a clear nothing resumes by itself

    def _hold_at_measured(self) -> None:
        for c in self.cfg.chains:
            for g in c.groups:
                pos = self.nodes[g.node_id].status.get("position_mm")
                if pos is not None:
                    self.tendon_cmd_mm[g.name] = float(pos)
            ang = self.nodes[c.shaft.node_id].status.get("angle_rad")
            if ang is not None:
                self.shaft_cmd_rad[c.name] = float(ang)

    # -- the robot-level machine -------------------------------------------------------------
    def _update(self, now_s: float, clear: bool = False) -> None:
        st = self.state
        if st == "CONNECTING":
            if self._stop_requested:
                self.robot.stop()  # type: ignore[attr-defined]
            elif all(self._ready_to_enable(m) for m in self.nodes.values()):
                self.robot.connected()  # type: ignore[attr-defined]
                self._event("connected", nodes=sorted(self.nodes))
                self._start_configure(now_s)
        elif st == "CONFIGURING":
            if self._stop_requested:
                self.robot.stop()  # type: ignore[attr-defined]
            elif self._configure_done(now_s) and self.state == "CONFIGURING":
                self.robot.configured()  # type: ignore[attr-defined]
                self._event("configured", limits={str(k): {p.name: v for p, v in vs}
                                                  for k, vs in safety.node_limits(self.cfg).items()})
                self._enable_all(now_s)
        elif st == "ENABLING":
            if now_s - self._enabling_since_s > self.cfg.safety.connect_timeout_s:
                late = [f"{m.node_id} ({m.name}) is {m.state.name}" for m in self.nodes.values()
                        if m.state != NodeState.OPERATIONAL]
                self._fault(f"nodes not enabled after {self.cfg.safety.connect_timeout_s:g} s: {', '.join(late)}")
            elif all(m.state == NodeState.OPERATIONAL for m in self.nodes.values()):
                self.robot.enabled()  # type: ignore[attr-defined]
                self._event("enabled")
                self._start_prepare(now_s)
        elif st == "PREPARING":
            if self._prepare_done(now_s):
                self.robot.prepared()  # type: ignore[attr-defined]
                self._event("ready", q_deg=self.q_deg())
        elif st == "IDLE":
            self._check_tendons()
            if self.state == "FAULT":
                return
            if self._stop_requested:
                self.robot.stop()  # type: ignore[attr-defined]
            elif self.goals:
                self.robot.start()  # type: ignore[attr-defined]
                self._next_goal(now_s)
        elif st == "EXECUTING":
            self._check_tendons()
            if self.state == "EXECUTING":
                self._execute(now_s)
        elif st == "STOPPING":
            # nodes go back to PRE_OPERATIONAL and hold; no watchdog trips when the host leaves
            for node_id in sorted(self.nodes):
                self._pending_commands.append(encode("NodeCommand", node_id, command=int(Command.DISABLE)))
            self.robot.stopped()  # type: ignore[attr-defined]
            self._event("stopped", q_deg=self.q_deg(), all_locked=self.all_locked())
        elif st == "FAULT":
            self._hold_at_measured()
            if clear:
                self._clear(now_s)

    def _enable_all(self, now_s: float) -> None:
        # setpoints start from the measured state: no jump on enable
        self._hold_at_measured()
        self._enabling_since_s = now_s
        self._mode = Mode.POSITION
        for node_id in sorted(self.nodes):
            self._pending_commands.append(encode("NodeCommand", node_id, command=int(Command.ENABLE)))

    def _clear(self, now_s: float) -> None:
        """Clear faults and start over from the handshake: every node is identified again and
        its limits rewritten (it may have rebooted), then enabled from the measured state."""
        self._event("clear_faults", reason_was=self.fault_reason)
        for node_id, mon in sorted(self.nodes.items()):
            cmd = Command.CLEAR_FAULTS if (mon.state == NodeState.FAULT or mon.faults) else Command.DISABLE
            self._pending_commands.append(encode("NodeCommand", node_id, command=int(cmd)))
            mon.identify = None
            mon.identify_asked_s = -math.inf
            mon.params_todo = []
        self.fault_reason = None
        self._abort_goals("cleared after a fault")
        self._active = None
        self._connecting_since_s = now_s
        self.robot.clear()  # type: ignore[attr-defined]

    # -- start-up: lock every tendon that is not locked --------------------------------------
    def _start_prepare(self, now_s: float) -> None:
        self._prepare_moves = {}
        for c in self.cfg.chains:
            for g in c.groups:
                mon = self.nodes[g.node_id]
                tension = float(mon.status.get("tension_n", 0.0))
                if tension >= g.lock_tension_min_n:
                    if any(self.joints[(c.name, j)].state != "LOCKED" for j in g.joints):  # type: ignore[attr-defined]
                        self._commit_lock(c, g)  # e.g. a fault struck before the release took hold
                    continue
                for j in g.joints:
                    jm = self.joints[(c.name, j)]
                    if jm.state == "LOCKED":  # type: ignore[attr-defined]
                        jm.found_free()  # below the lock tension: not trusted to hold, lock it again
                    if jm.state != "LOCKING":  # type: ignore[attr-defined]
                        jm.lock()  # type: ignore[attr-defined]
                self._prepare_moves[g.name] = self._tendon_move(g, g.locked_position_mm, now_s)
                self._event("locking_at_start", chain=c.name, group=g.name, tension_n=tension)
        self._phase_start_s = now_s

    def _prepare_done(self, now_s: float) -> bool:
        pending = False
        for c in self.cfg.chains:
            for g in c.groups:
                mv = self._prepare_moves.get(g.name)
                if mv is None:
                    continue
                self.tendon_cmd_mm[g.name] = mv.position_at(now_s)
                if mv.done(now_s) and self._tension(g) >= g.lock_tension_min_n:
                    del self._prepare_moves[g.name]
                    self._commit_lock(c, g)
                elif now_s - self._phase_start_s > mv.duration_s + self.cfg.safety.lock_timeout_s:
                    self._fault(f"chain {c.name!r} group {g.name!r}: did not lock at start-up "
                                f"(tension {self._tension(g):.1f} N < {g.lock_tension_min_n:g} N)")
                    return False
                else:
                    pending = True
        return not pending

    # -- goals -------------------------------------------------------------------------------
    def _abort_goals(self, why: str) -> None:
        """The goal in progress (if any) and every queued one are dropped, and counted."""
        dropped = ([self._goal] if self._goal is not None else []) + list(self.goals)
        if dropped:
            self.goals_aborted += len(dropped)
            self._event("goals_aborted", level="warning", why=why, where=[g.where for g in dropped])
        self._goal = None
        self._plan = []
        self.goals.clear()

    def _next_goal(self, now_s: float) -> None:
        if self._stop_requested and self.goals:
            self._abort_goals("stop requested")
        if not self.goals:
            self._goal = None
            self.robot.finish()  # type: ignore[attr-defined]
            return
        self._goal = self.goals.pop(0)
        self._goal_start_s = now_s
        g = self._goal
        if isinstance(g, MoveJoint):
            q = list(self.q_rad[g.chain])
            q[g.joint - 1] = g.q_rad
            g = self._goal = Reconfigure(g.chain, tuple(q), g.where)
        if isinstance(g, Reconfigure):
            chain = self.cfg.chain(g.chain)
            try:
                from_teeth = [angle_to_tooth(q, chain.teeth) for q in self.q_rad[chain.name]]
                to_teeth = [angle_to_tooth(q, chain.teeth) for q in g.q_rad]
                self._plan = plan_reconfiguration(chain, from_teeth, to_teeth)
            except PlanError as e:
                self._event("goal_refused", level="error", where=g.where, error=str(e))
                self.goals_failed += 1
                self._goal = None
                self._next_goal(now_s)
                return
            self._event("goal_started", where=g.where, kind="reconfigure", chain=g.chain,
                        target_deg=[round(math.degrees(q), 6) for q in g.q_rad],
                        moves=[(m.joint, m.delta_teeth) for m in self._plan])
        else:
            self._plan = []
            self._event("goal_started", where=g.where, kind="wait", duration_s=g.duration_s)

    def _execute(self, now_s: float) -> None:
        g = self._goal
        if g is None:
            self._next_goal(now_s)
            return
        if isinstance(g, Wait):
            if self._stop_requested:
                self._abort_goals("stop requested")
                self._next_goal(now_s)
            elif now_s - self._goal_start_s + _EPS >= g.duration_s:
                self._goal_done(now_s)
            return
        if self._active is None:
            if not self._plan:
                self._goal_done(now_s)
                return
            if self._stop_requested:  # between joint moves: stop here, the goal is not reached
                self._abort_goals("stop requested")
                self._next_goal(now_s)
                return
            self._begin_move(self._plan.pop(0), now_s)
            if self._active is None:
                return
        self._advance_move(now_s)

    def _goal_done(self, now_s: float) -> None:
        self._event("goal_done", where=self._goal.where if self._goal else "", q_deg=self.q_deg())
        self.goals_done += 1
        self._goal = None
        self._next_goal(now_s)

    # -- one joint move ---------------------------------------------------------------------
    def _begin_move(self, mv: JointMove, now_s: float) -> None:
        chain = self.cfg.chain(mv.chain)
        group = chain.group_of_joint(mv.joint)
        for other in chain.groups:
            if other.name != group.name and self._tension(other) < other.lock_tension_min_n:
                self._fault(f"chain {chain.name!r}: cannot move joint {mv.joint}: group {other.name!r} is not locked "
                            f"(tension {self._tension(other):.1f} N < {other.lock_tension_min_n:g} N)")
                return
            if other.name != group.name and self.nodes[other.node_id].overloaded:
                # an overloaded ring may be tipped clear of its teeth: releasing another joint
                # would leave two free and the shaft would turn the wrong one
                self._fault(f"chain {chain.name!r}: cannot move joint {mv.joint}: group {other.name!r} is overloaded "
                            f"(tension {self._tension(other):.1f} N > locked {other.locked_tension_n:g} N)")
                return
        self._active = _ActiveMove(mv, _MovePhase.RELEASE, now_s,
                                   tendon_move=self._tendon_move(group, group.released_position_mm, now_s))
        for j in group.joints:
            self.joints[(chain.name, j)].release()  # type: ignore[attr-defined]
        self._event("joint_release", chain=chain.name, joint=mv.joint, group=group.name,
                    state="LOOSENING", delta_teeth=mv.delta_teeth)

    def _advance_move(self, now_s: float) -> None:
        a = self._active
        assert a is not None
        mv = a.move
        chain = self.cfg.chain(mv.chain)
        group = chain.group_of_joint(mv.joint)
        jm = self.joints[(chain.name, mv.joint)]
        sfty = self.cfg.safety
        elapsed = now_s - a.phase_start_s

        if a.phase == _MovePhase.RELEASE:
            assert a.tendon_move is not None
            self.tendon_cmd_mm[group.name] = a.tendon_move.position_at(now_s)
            if a.tendon_move.done(now_s) and self._tension(group) < sfty.free_tension_n:
                jm.freed()  # type: ignore[attr-defined]
                a.phase = _MovePhase.ROTATE
                a.phase_start_s = now_s
                a.shaft_start_rad = self._shaft_angle(chain)
                a.shaft_target_rad = a.shaft_start_rad + mv.delta_rad
                a.joint_start_rad = self.q_rad[chain.name][mv.joint - 1]
                # the commanded shaft may differ from the measured one by the tracking error
                self.shaft_cmd_rad[chain.name] = a.shaft_start_rad
                a.shaft_move = Move(a.shaft_start_rad, a.shaft_target_rad, _shaft_limits(chain), now_s)
                jm.rotate()  # type: ignore[attr-defined]
                self._event("joint_rotate", chain=chain.name, joint=mv.joint, state="ROTATING",
                            delta_deg=round(math.degrees(mv.delta_rad), 6))
            elif elapsed > a.tendon_move.duration_s + sfty.release_timeout_s:
                self._fault(f"chain {chain.name!r} joint {mv.joint}: tendon {group.name!r} did not release "
                            f"(tension {self._tension(group):.1f} N ≥ {sfty.free_tension_n:g} N)")
            return

        if a.phase == _MovePhase.ROTATE:
            assert a.shaft_move is not None
            self.shaft_cmd_rad[chain.name] = a.shaft_move.position_at(now_s)
            measured = self._shaft_angle(chain)
            self.q_rad[chain.name][mv.joint - 1] = a.joint_start_rad + (measured - a.shaft_start_rad)
            settled = a.shaft_move.done(now_s) and self._last_shaft_sent.get(chain.name) == a.shaft_target_rad
            if settled and abs(measured - a.shaft_target_rad) <= chain.shaft.position_tolerance_rad:
                a.phase = _MovePhase.LOCK
                a.phase_start_s = now_s
                a.tendon_move = self._tendon_move(group, group.locked_position_mm, now_s)
                jm.lock()  # type: ignore[attr-defined]
                self._event("joint_lock", chain=chain.name, joint=mv.joint, state="LOCKING")
            elif elapsed > a.shaft_move.duration_s + sfty.rotate_timeout_s:
                self._fault(f"chain {chain.name!r} joint {mv.joint}: shaft did not reach "
                            f"{math.degrees(a.shaft_target_rad):.2f}° (at {math.degrees(measured):.2f}°)")
            return

        if a.phase == _MovePhase.LOCK:
            assert a.tendon_move is not None
            self.tendon_cmd_mm[group.name] = a.tendon_move.position_at(now_s)
            if a.tendon_move.done(now_s) and self._tension(group) >= group.lock_tension_min_n:
                self._active = None
                tooth = self._commit_lock(chain, group)
                if tooth[mv.joint] != mv.to_tooth:
                    self._fault(f"chain {chain.name!r} joint {mv.joint}: relocked at tooth {tooth[mv.joint]} "
                                f"({tooth[mv.joint] * 360 / chain.teeth:g}°), expected tooth {mv.to_tooth}")
            elif elapsed > a.tendon_move.duration_s + sfty.lock_timeout_s:
                self._fault(f"chain {chain.name!r} joint {mv.joint}: tendon {group.name!r} did not lock "
                            f"(tension {self._tension(group):.1f} N < {group.lock_tension_min_n:g} N)")

    def _commit_lock(self, chain: ChainConfig, group: TendonGroupConfig) -> dict[int, int]:
        """The group's joints are locked: their estimates snap to a tooth, and the step is committed."""
        teeth: dict[int, int] = {}
        step = chain.tooth_rad
        for j in group.joints:
            q = self.q_rad[chain.name][j - 1]
            k = int(round(q / step))
            self.q_rad[chain.name][j - 1] = (k % chain.teeth) * step
            teeth[j] = k % chain.teeth
            jm = self.joints[(chain.name, j)]
            if jm.state != "LOCKED":  # type: ignore[attr-defined]
                if jm.state != "LOCKING":  # type: ignore[attr-defined]
                    jm.lock()  # type: ignore[attr-defined]
                jm.locked()  # type: ignore[attr-defined]
        self._event("joint_locked", chain=chain.name, joints=list(group.joints), group=group.name, state="LOCKED",
                    teeth=teeth, tension_n=round(self._tension(group), 2))
        self._event("committed", q_deg=self.q_deg(), journal=True)
        return teeth

    # -- helpers -----------------------------------------------------------------------------
    def all_locked(self) -> bool:
        return all(m.state == "LOCKED" for m in self.joints.values())  # type: ignore[attr-defined]

    def _tension(self, g: TendonGroupConfig) -> float:
        return float(self.nodes[g.node_id].status.get("tension_n", 0.0))

    def _shaft_angle(self, chain: ChainConfig) -> float:
        return float(self.nodes[chain.shaft.node_id].status.get("angle_rad", 0.0))

    def _tendon_move(self, g: TendonGroupConfig, target_mm: float, now_s: float) -> Move:
        start = self.tendon_cmd_mm.get(g.name)
        if start is None:
            start = float(self.nodes[g.node_id].status.get("position_mm", target_mm))
        limits = AxisLimits(g.max_speed_mm_s, g.max_accel_mm_s2, g.max_jerk_mm_s3)
        # a start above the limit (a reading, an overshoot) may still move down; never further up
        return Move(start, target_mm, limits, now_s, upper=max(safety.max_tendon_position_mm(g), start))

    def _setpoint_frames(self) -> list[Frame]:
        if self.state in ("CONNECTING", "CONFIGURING", "STOPPED") or (self.state == "ENABLING" and not self.tendon_cmd_mm):
            return []
        for c in self.cfg.chains:  # invariant 1 first, so every frame of the tick agrees on the mode
            shaft = self.shaft_cmd_rad.get(c.name)
            if (shaft is not None and self._mode == Mode.POSITION
                    and shaft != self._last_shaft_sent.get(c.name, shaft) and not safety.shaft_may_turn(c, self.joints)):
                self._fault(f"chain {c.name!r}: shaft commanded to turn while not exactly one single-joint "
                            f"group is free and rotating (invariant 1)")
        out = []
        counter = self._counter
        self._counter = (self._counter + 1) & 0xFF
        for c in self.cfg.chains:
            for g in c.groups:
                cmd = self.tendon_cmd_mm.get(g.name)
                if cmd is None:
                    continue
                safe = safety.clamp_tendon_position_mm(g, cmd)
                if safe != cmd:
                    self.stats["clamped_setpoints"] += 1
                    self._event("setpoint_clamped", level="warning", group=g.name, asked_mm=cmd, sent_mm=safe)
                out.append(encode("TendonSetpoint", g.node_id, position_mm=round(safe, 3), mode=int(self._mode),
                                  counter=counter, tension_n=0.0))
            shaft = self.shaft_cmd_rad.get(c.name)
            if shaft is None:
                continue
            self._last_shaft_sent[c.name] = shaft
            out.append(encode("ShaftSetpoint", c.shaft.node_id, angle_rad=round(shaft, 5), mode=int(self._mode),
                              counter=counter))
        return out

    def _event(self, event: str, level: str = "info", **fields: Any) -> None:
        self._events.append({"t": round(self._now_s, 6), "event": event, "level": level, **fields})


def _shaft_limits(chain: ChainConfig) -> AxisLimits:
    s = chain.shaft
    return AxisLimits(s.max_speed_rad_s, s.max_accel_rad_s2, s.max_jerk_rad_s3)


def _fault_names(bits: int) -> list[str]:
    return [f.name for f in Fault if f.value and bits & f.value]  # type: ignore[misc]
