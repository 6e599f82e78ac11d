"""Node supervision: what the host knows of every node, and the node lifecycle it drives.

Per node a :class:`NodeMonitor` keeps the last heartbeat (state, latched faults, protocol), the
Identify, the last status frame and its rolling counter. :class:`NodeSupervisor` runs the
handshake (Identify checked: protocol major, node kind, DBC hash; a missed boot Identify is asked
for again), writes and reads back every node's limits, enables (retrying ENABLE for a node that
did not go OPERATIONAL), checks health on every tick (heartbeat age, telemetry age, state, fault
bits) and, at stop, disables the nodes and waits, bounded, until each reports PRE_OPERATIONAL.

It never raises into the loop: a problem is returned as a one-line reason for the controller to
latch FAULT with.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable

from firmware_protocol import (
    PROTOCOL_VERSION,
    Command,
    Fault,
    Frame,
    NodeKind,
    NodeState,
    ParamId,
    ParamOp,
    ParamStatus,
    dbc_hash_u32,
    encode,
)
from plc_ctrl.config import RobotConfig

from . import safety

IDENTIFY_RETRY_S = 0.25
ENABLE_RETRY_S = 0.25
DISABLE_RETRY_S = 0.25
PARAM_TIMEOUT_S = 0.1
PARAM_TRIES = 3

EventFn = Callable[..., None]


def fault_names(bits: int) -> list[str]:
    return [f.name for f in Fault if f.value and bits & f.value]  # type: ignore[misc]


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
    stale_frames: int = 0  # repeats and late copies of status frames, dropped
    samples: int = 0  # status frames taken (fresh ones)
    last_received: dict[str, Any] = field(default_factory=dict)  # the last status frame, even if refused
    implausible: int = 0  # samples refused as a jump no motor makes
    identify: dict[str, int] | None = None  # the node's Identify: protocol, kind, DBC hash
    cleared_at_start: bool = False
    identify_asked_s: float = -math.inf
    command_sent_s: float = -math.inf  # the last ENABLE / DISABLE sent
    # parameter writes before enabling: (param, value) still to go, the one in flight
    params_todo: list[tuple[ParamId, float]] = field(default_factory=list)
    param_seq: int = 0
    param_sent_s: float = -math.inf
    param_tries: int = 0

    @property
    def who(self) -> str:
        return f"node {self.node_id} ({self.name})"

    def on_status(self, now_s: float, signals: dict[str, Any]) -> bool:
        """Take a status frame; False for a repeat or a late copy of an older one (same or an older
        rolling counter), which is dropped: it is not news, and not 255 lost frames either."""
        c = int(signals["counter"])
        if self.status_counter is not None:
            ahead = (c - self.status_counter) & 0xFF
            if ahead == 0 or ahead > 127:
                self.stale_frames += 1
                return False
            self.counter_gaps += ahead - 1
        self.status_counter = c
        self.status = signals
        self.last_status_s = now_s
        self.samples += 1
        return True


class NodeSupervisor:
    def __init__(self, cfg: RobotConfig, event: EventFn, clear_node_faults_at_start: bool = False):
        self.cfg = cfg
        self._event = event
        self.clear_node_faults_at_start = clear_node_faults_at_start
        self.nodes: dict[int, NodeMonitor] = {}
        for c in cfg.chains:
            for g in c.groups:
                self.nodes[g.node_id] = NodeMonitor(g.node_id, NodeKind.TENDON, g.name)
            self.nodes[c.shaft.node_id] = NodeMonitor(c.shaft.node_id, NodeKind.SHAFT, f"{c.name}.shaft")
        self.commands: list[Frame] = []  # lifecycle and parameter frames for this tick
        self._dbc_hash = dbc_hash_u32()
        self._phase_since_s = 0.0
        self._clearing = False  # an operator's clear: faults the nodes show in this handshake are cleared

    def take_commands(self) -> list[Frame]:
        out, self.commands = self.commands, []
        return out

    def _command(self, mon: NodeMonitor, command: Command, now_s: float) -> None:
        mon.command_sent_s = now_s
        self.commands.append(encode("NodeCommand", mon.node_id, command=int(command)))

    # -- ingest ---------------------------------------------------------------------------
    def on_heartbeat(self, mon: NodeMonitor, s: dict[str, Any], now_s: float) -> bool:
        state = int(s["state"])
        try:
            new_state = NodeState(state)
        except ValueError:  # not a heartbeat we can trust: it does not refresh the node
            self._event("protocol_error", level="warning", error=f"node {mon.node_id} reports unknown state {state}")
            return False
        first = not mon.seen
        mon.seen = True
        mon.last_heartbeat_s = now_s
        mon.protocol = (int(s["protocol_major"]), int(s["protocol_minor"]))
        mon.faults = int(s["fault_bits"])
        if first or new_state != mon.state:
            self._event("node_state", node=mon.node_id, name=mon.name, state=new_state.name,
                        faults=fault_names(mon.faults))
        mon.state = new_state
        return True

    def on_identify(self, mon: NodeMonitor, s: dict[str, Any]) -> None:
        mon.identify = {k: int(s[k]) for k in ("protocol_major", "protocol_minor", "node_kind", "dbc_hash")}
        self._event("node_identify", node=mon.node_id, name=mon.name,
                    protocol=f"{mon.identify['protocol_major']}.{mon.identify['protocol_minor']}",
                    kind=mon.identify["node_kind"], dbc_hash=f"{mon.identify['dbc_hash']:08x}")

    # -- CONNECTING: heartbeats, Identify, protocol ----------------------------------------
    def start_connecting(self, now_s: float) -> None:
        self._phase_since_s = now_s

    def connect(self, now_s: float) -> tuple[bool, str | None]:
        """(every node ready to configure, a reason to fault)."""
        for mon in self.nodes.values():
            if mon.seen and mon.protocol and mon.protocol[0] != PROTOCOL_VERSION[0]:
                return False, (f"{mon.who} speaks protocol {mon.protocol[0]}.{mon.protocol[1]}, this host speaks "
                               f"{PROTOCOL_VERSION[0]}.{PROTOCOL_VERSION[1]}: refusing it")
            if mon.identify is not None:
                problem = self.identify_problem(mon)
                if problem:
                    return False, f"{mon.who}: {problem}: refusing it"
            elif mon.seen and now_s - mon.identify_asked_s >= IDENTIFY_RETRY_S:
                # missed its boot Identify (the host started later): ask for one
                mon.identify_asked_s = now_s
                self._command(mon, Command.IDENTIFY, now_s)
            if mon.seen and mon.state == NodeState.FAULT and self.clear_node_faults_at_start and not mon.cleared_at_start:
                # the operator asked for it (plcd --clear-faults): faults latched before we started
                mon.cleared_at_start = True
                self._event("clear_faults_at_start", level="warning", node=mon.node_id, name=mon.name,
                            faults=fault_names(mon.faults))
                self._command(mon, Command.CLEAR_FAULTS, now_s)
            elif (self._clearing and mon.seen and mon.state == NodeState.FAULT
                  and now_s - mon.command_sent_s >= ENABLE_RETRY_S):
                # a clear sent before the node's heartbeat showed its fault (an e-stop a tick ago)
                self._command(mon, Command.CLEAR_FAULTS, now_s)
        if all(self._ready_to_configure(m) for m in self.nodes.values()):
            self._clearing = False
            return True, None
        timeout = self.cfg.safety.connect_timeout_s
        if now_s - self._phase_since_s > timeout:
            missing = [self._why_not_ready(m, now_s) for m in self.nodes.values() if not self._ready_to_configure(m)]
            return False, f"nodes not ready after {timeout:g} s: {'; '.join(missing)}"
        return False, None

    def _ready_to_configure(self, mon: NodeMonitor) -> bool:
        return (mon.seen and mon.state == NodeState.PRE_OPERATIONAL and mon.protocol is not None
                and mon.protocol[0] == PROTOCOL_VERSION[0] and bool(mon.status)
                and mon.identify is not None and not self.identify_problem(mon))

    def _why_not_ready(self, mon: NodeMonitor, now_s: float) -> str:
        if not mon.seen:
            return f"{mon.who}: no heartbeat"
        silent_s = now_s - mon.last_heartbeat_s
        if silent_s > self.cfg.safety.heartbeat_timeout_s:  # what it said last is not what it is now
            return f"{mon.who}: no heartbeat for {silent_s:.1f} s (last seen {mon.state.name}): is it there?"
        if mon.state == NodeState.FAULT and self._clearing:  # it latched again on every clear sent
            return (f"{mon.who} is in FAULT with faults {fault_names(mon.faults)} again after the clear: what "
                    f"latched it is still there{self._what_persists(mon)}")
        if mon.state == NodeState.FAULT:
            return (f"{mon.who} is in FAULT with faults {fault_names(mon.faults)} from before: check it, "
                    f"then start plcd with --clear-faults")
        if mon.state != NodeState.PRE_OPERATIONAL:
            return f"{mon.who} is {mon.state.name}, not PRE_OPERATIONAL"
        if not mon.status:
            return f"{mon.who}: no status frames"
        if mon.identify is None:
            return f"{mon.who}: no Identify"
        return f"{mon.who}: {self.identify_problem(mon)}"

    def _what_persists(self, mon: NodeMonitor) -> str:
        tension = mon.status.get("tension_n")
        if not mon.faults & Fault.OVER_TENSION or tension is None:
            return ""
        limit = next(g.max_tension_n for g in self.cfg.groups if g.node_id == mon.node_id)
        return (f" (its tendon reads {tension:.1f} N, above its max_tension_n {limit:g} N: a held actuator "
                f"cannot ease it; take the load off the robot, or slacken that tendon by hand, then clear)")

    def identify_problem(self, mon: NodeMonitor) -> str:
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

    # -- CONFIGURING: write every node's limits, read them back ------------------------------
    def start_configure(self, now_s: float) -> None:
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
        self.commands.append(encode("ParamRequest", mon.node_id, param_id=int(pid), op=int(ParamOp.WRITE),
                                    seq=mon.param_seq, value=value))

    def on_param_response(self, mon: NodeMonitor, s: dict[str, Any], now_s: float, configuring: bool) -> str | None:
        """A reason to fault, or None."""
        if not configuring or not mon.params_todo or int(s["seq"]) != mon.param_seq:
            return None  # late or stray: the request it answers was already settled
        pid, wanted = mon.params_todo[0]
        status, got = int(s["status"]), float(s["value"])
        if int(s["param_id"]) != int(pid) or status != ParamStatus.OK or abs(got - wanted) > 1.5e-3:
            try:
                status_name = ParamStatus(status).name
            except ValueError:
                status_name = str(status)
            return (f"{mon.who}: parameter {pid.name}: wrote {wanted:g}, node answered "
                    f"{status_name} with {got:g} in effect")
        mon.params_todo.pop(0)
        mon.param_tries = 0
        if mon.params_todo:
            self._send_param(mon, now_s)
        return None

    def configure(self, now_s: float) -> tuple[bool, str | None]:
        pending = False
        for mon in self.nodes.values():
            if not mon.params_todo:
                continue
            pending = True
            if now_s - mon.param_sent_s > PARAM_TIMEOUT_S:
                if mon.param_tries >= PARAM_TRIES:
                    return False, f"{mon.who}: no answer to parameter {mon.params_todo[0][0].name} after {PARAM_TRIES} tries"
                self._send_param(mon, now_s)
        return not pending, None

    # -- ENABLING: ENABLE every node, again where it did not take ----------------------------
    def start_enable(self, now_s: float) -> None:
        self._phase_since_s = now_s
        for node_id in sorted(self.nodes):
            self._command(self.nodes[node_id], Command.ENABLE, now_s)

    def enable(self, now_s: float) -> tuple[bool, str | None]:
        late = [m for m in self.nodes.values() if m.state != NodeState.OPERATIONAL]
        if not late:
            return True, None
        timeout = self.cfg.safety.connect_timeout_s
        if now_s - self._phase_since_s > timeout:
            return False, (f"nodes not enabled after {timeout:g} s: "
                           + ", ".join(f"{m.node_id} ({m.name}) is {m.state.name}" for m in late))
        for mon in late:  # a lost ENABLE is sent again
            if mon.state == NodeState.PRE_OPERATIONAL and now_s - mon.command_sent_s >= ENABLE_RETRY_S:
                self._event("enable_retry", level="warning", node=mon.node_id, name=mon.name)
                self._command(mon, Command.ENABLE, now_s)
        return False, None

    # -- STOPPING: DISABLE every node, and wait (bounded) until each says PRE_OPERATIONAL ----
    def start_disable(self, now_s: float) -> None:
        self._phase_since_s = now_s
        for node_id in sorted(self.nodes):
            self._command(self.nodes[node_id], Command.DISABLE, now_s)

    def disable(self, now_s: float) -> tuple[bool, list[str]]:
        """(done, the nodes that did not go PRE_OPERATIONAL in time — then it is done anyway)."""
        still = [m for m in self.nodes.values() if m.state == NodeState.OPERATIONAL]
        if not still:
            return True, []
        if now_s - self._phase_since_s > self.cfg.safety.stop_timeout_s:
            return True, [f"{m.who} is still {m.state.name}" for m in still]
        for mon in still:
            if now_s - mon.command_sent_s >= DISABLE_RETRY_S:
                self._command(mon, Command.DISABLE, now_s)
        return False, []

    # -- FAULT → clear ---------------------------------------------------------------------------
    def clear(self, now_s: float) -> None:
        """Clear every node's faults and forget what the handshake learnt: it runs again (a node
        may have rebooted meanwhile)."""
        for node_id, mon in sorted(self.nodes.items()):
            cmd = Command.CLEAR_FAULTS if (mon.state == NodeState.FAULT or mon.faults) else Command.DISABLE
            self._command(mon, cmd, now_s)
            mon.identify = None
            mon.identify_asked_s = -math.inf
            mon.params_todo = []
        self._phase_since_s = now_s
        self._clearing = True

    def plausible_shaft(self, mon: NodeMonitor, s: dict[str, Any], now_s: float, chain: Any) -> bool:
        """A shaft angle the dead reckoning counts from must be one the motor can have reached:
        a sample that jumps from both the last taken and the last received one is a spike, and is
        refused (a real jump is taken one sample later, when the next agrees with it)."""
        prev = mon.last_received.get("angle_rad")
        mon.last_received = s
        taken = mon.status.get("angle_rad")
        if taken is None or prev is None:
            return True
        dt = max(now_s - mon.last_status_s, 1.0 / self.cfg.bus.status_rate_hz)
        reach = 2.0 * chain.shaft.max_speed_rad_s * dt + chain.shaft.position_tolerance_rad
        a = float(s["angle_rad"])
        if abs(a - float(taken)) <= reach or abs(a - float(prev)) <= reach:
            return True
        mon.implausible += 1
        self._event("implausible_sample", level="warning", node=mon.node_id, name=mon.name, angle_rad=a,
                   last_rad=round(float(taken), 5))
        return False

    # -- health, every tick once configured -----------------------------------------------------
    def health(self, now_s: float, top_state: str) -> str | None:
        if top_state in ("PREPARING", "IDLE", "EXECUTING"):  # every node must be OPERATIONAL, no faults
            sfty = self.cfg.safety
            heartbeat_s, telemetry_s, operational = sfty.heartbeat_timeout_s, sfty.telemetry_timeout_s, NodeState.OPERATIONAL
            for mon in self.nodes.values():  # the common case: nothing to say, in a few comparisons
                if (now_s - mon.last_heartbeat_s > heartbeat_s or now_s - mon.last_status_s > telemetry_s
                        or mon.state != operational or mon.faults):
                    break
            else:
                return None
        return self._problem(now_s, top_state)

    def _problem(self, now_s: float, top_state: str) -> str | None:
        """The first node's problem, in node order, if any (see health)."""
        sfty = self.cfg.safety
        for mon in self.nodes.values():
            if now_s - mon.last_heartbeat_s > sfty.heartbeat_timeout_s:
                return (f"{mon.who}: heartbeat late "
                        f"({now_s - mon.last_heartbeat_s:.3f} s > {sfty.heartbeat_timeout_s:g} s)")
            if now_s - mon.last_status_s > sfty.telemetry_timeout_s:
                return (f"{mon.who}: telemetry stale "
                        f"({now_s - mon.last_status_s:.3f} s > {sfty.telemetry_timeout_s:g} s)")
            lifecycle = top_state in ("CONFIGURING", "ENABLING") or (
                top_state == "STOPPING" and mon.state == NodeState.PRE_OPERATIONAL)
            if not lifecycle and mon.state != NodeState.OPERATIONAL:
                return (f"{mon.who} is {mon.state.name}"
                        + (f" with faults {fault_names(mon.faults)}" if mon.faults else ""))
            if mon.faults and top_state != "ENABLING":  # a clear takes a heartbeat to show
                return f"{mon.who} reports faults {fault_names(mon.faults)}"
        return None


# A gap between two ticks longer than HOST_STALL_PERIODS periods and a quarter of the node watchdog
# is a host stall (the process was stopped, starved or paged out), said as an event; a fault within
# HOST_STALL_BLAME_S after it names it.
HOST_STALL_PERIODS = 5
HOST_STALL_WATCHDOG_SHARE = 0.25
HOST_STALL_BLAME_S = 1.0


class HostStall:
    """What the controller sees of a host stall: the gap between two ticks' times (its clock
    alone: deterministic). A node's fault soon after one (its watchdog, a late heartbeat) names it."""

    def __init__(self, cfg: RobotConfig, event: Callable[..., None]):
        self.cfg = cfg
        self.event = event
        self.last: tuple[float, float] | None = None  # the last stall: (no tick from, to) s
        self.gap_s = max(HOST_STALL_PERIODS * cfg.period_s, HOST_STALL_WATCHDOG_SHARE * cfg.bus.node_watchdog_s)

    def between_ticks(self, from_s: float, to_s: float) -> None:
        if to_s - from_s > self.gap_s:
            self.last = (from_s, to_s)
            self.event("host_stall", level="warning", no_tick_ms=round((to_s - from_s) * 1e3, 1),
                       since_t=round(from_s, 6), node_watchdog_s=self.cfg.bus.node_watchdog_s)

    def blame(self, reason: str, now_s: float) -> str:
        """A node's fault soon after a stall: the stall is named."""
        if self.last is None or now_s - self.last[1] > HOST_STALL_BLAME_S or not reason.startswith("node "):
            return reason
        a, b = self.last
        return (f"{reason} — after a host stall: no control tick for {(b - a) * 1e3:.1f} ms (t={a:.3f}–{b:.3f} s; "
                f"the nodes' watchdogs trip at {self.cfg.bus.node_watchdog_s * 1e3:g} ms)")
