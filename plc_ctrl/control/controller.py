"""The deterministic core: ``Controller.step(now_s, frames_in) -> frames_out``.

It reads no clock, never sleeps and does no I/O: the same config, goals and frames give the same
frames out. Events (for the log) and journal records are collected and drained by the shell.

The controller orchestrates the parts, one concept a file:

- ``nodes.py``      node supervision: handshake, Identify, limits, enable, health, stop
- ``tendons.py``    what each tendon is commanded (ramps, modes, programmed stiffness)
- ``moves.py``      one joint move: release → rotate → lock → verify
- ``goals/``        one executor per goal kind, each the child state of EXECUTING that runs it
- ``estimate.py``   the joint estimate, known or uncertain, and its journal record
- ``overload.py``   the tendons' health and overload watch
- ``states.py``     the robot's hierarchical machine and the joints' machine
"""

from __future__ import annotations

import math
from typing import Any

from firmware_protocol import DecodeMemo, Frame, Mode, ProtocolError, encode
from plc_ctrl.config import ChainConfig, RobotConfig, TendonGroupConfig

from . import safety
from .estimate import Estimate
from .goals.base import Executor
from .goals.registry import executor_for
from .goals.kinds import KEEP_LOAD, DeclaredLoad, Goal, MoveJoint, Reconfigure, Wait, goal_kind
from .nodes import NodeMonitor, NodeSupervisor
from .locking import PENDING, Locking
from .overload import TendonWatch
from .setpoint_frames import SetpointFrames
from .planner import moves_hold_problem, programmed_hold_problem
from .recent import Recent
from .states import (UNLOCKED, JointModel, RobotModel, begin_trigger, fire_group, make_joint_machine,
                     make_robot_machine, phase_trigger)
from .tendons import TendonDriver, tension_tolerance_n

__all__ = ["Controller", "Goal", "MoveJoint", "Reconfigure", "Wait", "DeclaredLoad", "NodeMonitor"]

# Goal records kept: the newest 10 000 (plcd runs for weeks; the soak ends ~3000 goals per 10^6
# ticks). A shipped task has at most 11 goals and a test 48, so a one-shot run reports all of its
# goals; the event log has every goal's end (goal_done, goal_failed, goal_refused, goals_aborted).
GOAL_RECORDS_KEPT = 10_000
# A gap between two ticks longer than HOST_STALL_PERIODS periods and a quarter of the node watchdog
# is a host stall (the process was stopped, starved or paged out), said as an event; a fault within
# HOST_STALL_BLAME_S after it names it.
HOST_STALL_PERIODS = 5
HOST_STALL_WATCHDOG_SHARE = 0.25
HOST_STALL_BLAME_S = 1.0


class Controller:
    def __init__(self, cfg: RobotConfig, q_rad: dict[str, list[float]] | None = None,
                 clear_node_faults_at_start: bool = False, *, estimate: Estimate | None = None,
                 journal_required: bool = False, plan_in_tick: bool = True):
        self.cfg = cfg
        self.plan_in_tick = plan_in_tick  # False: a goal's IK or search comes from the dry run, never a tick
        self.robot = RobotModel()
        make_robot_machine(self.robot)
        self.joints: dict[tuple[str, int], JointModel] = {}
        for c in cfg.chains:
            for j in range(1, c.n_joints + 1):
                self.joints[(c.name, j)] = JointModel(c.name, j)
        make_joint_machine(list(self.joints.values()))
        self._chain_joints = {c.name: [self.joints[(c.name, j)] for j in range(1, c.n_joints + 1)] for c in cfg.chains}
        self._group_joints = {g.name: [self.joints[(c.name, j)] for j in g.joints] for c in cfg.chains for g in c.groups}
        self.supervisor = NodeSupervisor(cfg, self.event, clear_node_faults_at_start)
        self.nodes: dict[int, NodeMonitor] = self.supervisor.nodes
        self._group_of_node: dict[int, tuple[ChainConfig, TendonGroupConfig]] = {
            g.node_id: (c, g) for c in cfg.chains for g in c.groups}
        self._chain_of_shaft = {c.shaft.node_id: c for c in cfg.chains}
        self.tendons: dict[str, TendonDriver] = {
            g.name: TendonDriver(g, target_tension_n=g.locked_tension_n) for g in cfg.groups}
        self.watch = TendonWatch(self)
        self.locking = Locking(self)
        self.estimate = estimate if estimate is not None else Estimate(cfg, q_rad)

        self.shaft_cmd_rad: dict[str, float] = {}
        self.shaft_torque_limit_nmm: dict[str, float] = {}  # a screw drives the chain's shaft torque-limited
        self.last_shaft_sent: dict[str, float] = {}
        self.holding = False  # after a fault every setpoint is HOLD at the measured state
        self._counter = 0
        self._setpoint_frames_cache = SetpointFrames()
        self._decode = DecodeMemo()  # a still node sends the same 256 status frames over and over
        # per chain, in frame order: its tendon groups (config, node, driver) and its shaft's monitor
        self._setpoint_lanes = [(c, [(g, g.node_id, self.tendons[g.name]) for g in c.groups], self.nodes[c.shaft.node_id])
                                for c in cfg.chains]

        self.goals: list[Goal] = []
        self._exec: Executor | None = None
        self.declared_load: dict[str, DeclaredLoad] = {}
        self.goal_records: Recent[dict[str, Any]] = Recent(GOAL_RECORDS_KEPT)
        self._needed: dict[str, set[int]] = {}  # chain → joints the goals that ran relied on
        self._prepare: dict[str, tuple[ChainConfig, TendonGroupConfig]] = {}
        self._phase_start_s = 0.0
        self.stop_requested = False
        self._clear_requested = False
        self._estop_requested = False

        self.journal_required = journal_required
        self._journal_seq = 0
        self._journal_acked = 0
        self._journal_problem: str | None = None
        self._journal_out: list[tuple[int, dict[str, Any]]] = []

        self.fault_reason: str | None = None
        self.nodes_not_disabled: list[str] = []  # at stop: still OPERATIONAL (their watchdogs will trip)
        self.goals_done = 0
        self.goals_failed = 0
        self.goals_aborted = 0
        self.stats = {"ticks": 0, "protocol_errors": 0, "unknown_nodes": 0, "clamped_setpoints": 0,
                      "frames_in": 0, "frames_out": 0, "overloads": 0, "stale_frames": 0,
                      "implausible_samples": 0}
        self._events: list[dict[str, Any]] = []
        self._now_s = 0.0
        self._stall: tuple[float, float] | None = None  # the last host stall: (no tick from, to) s
        self._stall_gap_s = max(HOST_STALL_PERIODS * cfg.period_s, HOST_STALL_WATCHDOG_SHARE * cfg.bus.node_watchdog_s)

    # -- inputs from the shell (between ticks) --------------------------------------------
    def submit(self, goals: list[Goal]) -> None:
        self.goals.extend(goals)

    def request_stop(self) -> None:
        """Finish the joint move in progress (teeth must mesh on a tooth), drop the rest, stop."""
        self.stop_requested = True

    def request_clear_faults(self) -> None:
        self._clear_requested = True

    def request_estop(self) -> None:
        self._estop_requested = True

    def ack_journal(self, durable_seq: int, problem: str | None = None) -> None:
        """The shell's word on the journal: every record up to ``durable_seq`` is on disk."""
        self._journal_acked = max(self._journal_acked, durable_seq)
        self._journal_problem = problem

    # -- what the shell reads ---------------------------------------------------------------
    @property
    def state(self) -> str:
        return self.robot.state  # type: ignore[attr-defined]

    @property
    def top_state(self) -> str:
        return self.robot.top

    @property
    def busy(self) -> bool:
        return bool(self.goals) or self._exec is not None

    @property
    def q_rad(self) -> dict[str, list[float]]:
        return self.estimate.q_rad

    def drain_events(self) -> list[dict[str, Any]]:
        ev, self._events = self._events, []
        return ev

    def drain_journal(self) -> list[tuple[int, dict[str, Any]]]:
        out, self._journal_out = self._journal_out, []
        return out

    def joint_history(self) -> dict[str, dict[int, list[str]]]:
        out: dict[str, dict[int, list[str]]] = {}
        for (chain, j), m in self.joints.items():
            out.setdefault(chain, {})[j] = list(m.history)
        return out

    def records_dropped(self) -> dict[str, int]:
        """How many of the oldest goal records and states the windows dropped (0: the lists are whole)."""
        return {"goals": self.goal_records.dropped, "robot_states": self.robot.history.dropped,
                "joint_states": sum(m.history.dropped for m in self.joints.values())}

    def q_deg(self) -> dict[str, list[float]]:
        return self.estimate.q_deg()

    def all_locked(self) -> bool:
        return all(m.state == "LOCKED" for m in self.joints.values())  # type: ignore[attr-defined]

    def needed_uncertain(self) -> dict[str, list[int]]:
        """Per chain, the joints a goal that ran relied on (moved, set, located) that are uncertain now."""
        needed: dict[str, set[int]] = {c.name: set() for c in self.cfg.chains}
        for chain, joints in self._needed.items():
            needed[chain] |= joints
        return {c: sorted(j for j in js if not self.estimate.known(c, j)) for c, js in needed.items()}

    def tension_report(self) -> dict[str, float]:
        return {g.name: round(self.tension(g), 2) for g in self.cfg.groups}

    # -- the tick ----------------------------------------------------------------------------
    def step(self, now_s: float, frames_in: list[Frame]) -> list[Frame]:
        if self.stats["ticks"] and now_s - self._now_s > self._stall_gap_s:
            self._host_stalled(self._now_s, now_s)
        self._now_s = now_s
        self.stats["ticks"] += 1
        self.stats["frames_in"] += len(frames_in)
        for f in frames_in:
            self._ingest(f, now_s)
        out: list[Frame] = []
        if self._estop_requested:
            self._estop_requested = False
            out.append(encode("EStop", reason=1))
            self.fault("e-stop requested")
        clear, self._clear_requested = self._clear_requested, False
        if clear and self.top_state != "FAULT":
            self.event("clear_ignored", level="warning", state=self.state)  # a clear acts on a fault now, not later
            clear = False
        try:
            self._update(now_s, clear)
        except Exception as e:  # a bug must hold the robot, not kill the daemon
            self.fault(f"internal error: {type(e).__name__}: {e}")
        out.extend(self.supervisor.take_commands())
        out.extend(self._setpoint_frames())
        self.stats["frames_out"] += len(out)
        return out

    # -- ingest ------------------------------------------------------------------------------
    def _ingest(self, f: Frame, now_s: float) -> None:
        try:
            msg = self._decode(f)
        except ProtocolError as e:
            self.stats["protocol_errors"] += 1
            self.event("protocol_error", level="warning", error=str(e), can_id=f.can_id, data=f.data.hex())
            return
        mon = self.nodes.get(msg.node_id)
        if mon is None:
            if msg.node_id != 0:
                self.stats["unknown_nodes"] += 1
            return
        if msg.name == "Heartbeat":
            if not self.supervisor.on_heartbeat(mon, msg.signals, now_s):
                self.stats["protocol_errors"] += 1
        elif msg.name == "Identify":
            self.supervisor.on_identify(mon, msg.signals)
        elif msg.name == "ParamResponse":
            problem = self.supervisor.on_param_response(mon, msg.signals, now_s, self.top_state == "CONFIGURING")
            if problem:
                self.fault(problem)
        elif msg.name in ("TendonStatus", "ShaftStatus"):
            owner = self._group_of_node.get(mon.node_id)
            expected = "TendonStatus" if owner is not None else "ShaftStatus"
            if msg.name != expected:
                self.stats["protocol_errors"] += 1
                self.event("protocol_error", level="warning",
                           error=f"node {mon.node_id} ({mon.name}) sent {msg.name}, expected {expected}")
                return
            signals = msg.signals
            if owner is None and not self._plausible_shaft(mon, signals, now_s):
                self.stats["implausible_samples"] += 1
                return
            if not mon.on_status(now_s, signals):
                self.stats["stale_frames"] += 1
                return
            if owner is not None:
                self.watch.on_sample(owner[1], float(signals["tension_n"]), float(signals["position_mm"]))
        # frames from other hosts (setpoints, commands) are not ours to act on

    def _plausible_shaft(self, mon: NodeMonitor, s: dict[str, Any], now_s: float) -> bool:
        """A shaft angle the dead reckoning counts from must be one the motor can have reached:
        a sample that jumps from both the last taken and the last received one is a spike, and is
        refused (a real jump is taken one sample later, when the next agrees with it)."""
        prev = mon.last_received.get("angle_rad")
        mon.last_received = s
        taken = mon.status.get("angle_rad")
        if taken is None or prev is None:
            return True
        chain = self._chain_of_shaft[mon.node_id]
        dt = max(now_s - mon.last_status_s, 1.0 / self.cfg.bus.status_rate_hz)
        reach = 2.0 * chain.shaft.max_speed_rad_s * dt + chain.shaft.position_tolerance_rad
        a = float(s["angle_rad"])
        if abs(a - float(taken)) <= reach or abs(a - float(prev)) <= reach:
            return True
        mon.implausible += 1
        self.event("implausible_sample", level="warning", node=mon.node_id, name=mon.name, angle_rad=a,
                   last_rad=round(float(taken), 5))
        return False

    # -- faults ------------------------------------------------------------------------------
    def _host_stalled(self, from_s: float, to_s: float) -> None:
        """No tick between ``from_s`` and ``to_s``: the host was stopped or starved, and the nodes'
        watchdogs may have tripped meanwhile — a fault that follows is blamed on it."""
        self._stall = (from_s, to_s)
        self.event("host_stall", level="warning", no_tick_ms=round((to_s - from_s) * 1e3, 1), since_t=round(from_s, 6),
                   node_watchdog_s=self.cfg.bus.node_watchdog_s)

    def _after_stall(self, reason: str) -> str:
        """A node's fault (its watchdog, a late heartbeat) soon after a stall: the stall is named."""
        if (self._stall is None or self._now_s - self._stall[1] > HOST_STALL_BLAME_S
                or not reason.startswith("node ")):
            return reason
        a, b = self._stall
        return (f"{reason} — after a host stall: no control tick for {(b - a) * 1e3:.1f} ms (t={a:.3f}–{b:.3f} s; "
                f"the nodes' watchdogs trip at {self.cfg.bus.node_watchdog_s * 1e3:g} ms)")

    def fault(self, reason: str) -> None:
        if self.top_state == "FAULT":
            return
        reason = self._after_stall(reason)
        self.fault_reason = reason
        prev = self.state
        self.robot.fault()  # type: ignore[attr-defined]
        self.holding = True
        self.locking.drop()
        self.shaft_torque_limit_nmm.clear()  # a held shaft is back at its configured limit
        self.hold_at_measured()
        if self._exec is not None:
            self._exec.on_fault(self._now_s)
            self._end_goal(self._exec, "failed", reason)
        self.event("fault", level="error", reason=reason, previous_state=prev)
        self._abort_goals("fault")  # a fault ends the task: after a clear nothing resumes by itself

    def hold_at_measured(self) -> None:
        for c in self.cfg.chains:
            for g in c.groups:
                pos = self.nodes[g.node_id].status.get("position_mm")
                if pos is not None:
                    self.tendons[g.name].hold(float(pos))
            ang = self.nodes[c.shaft.node_id].status.get("angle_rad")
            if ang is not None:
                self.shaft_cmd_rad[c.name] = float(ang)

    # -- the robot-level machine -------------------------------------------------------------
    def _update(self, now_s: float, clear: bool) -> None:
        self.watch.observe(now_s)
        top = self.top_state
        if top in ("CONFIGURING", "ENABLING", "PREPARING", "IDLE", "EXECUTING"):
            problem = self.supervisor.health(now_s, top)
            if problem:
                self.fault(problem)
                return
        getattr(self, f"_tick_{top.lower()}")(now_s, clear)

    def _tick_connecting(self, now_s: float, clear: bool) -> None:
        ready, problem = self.supervisor.connect(now_s)
        if problem:
            self.fault(problem)
        elif self.stop_requested:
            self._begin_stop(now_s)
        elif ready:
            self.robot.connected()  # type: ignore[attr-defined]
            self.event("connected", nodes=sorted(self.nodes))
            self.supervisor.start_configure(now_s)

    def _tick_configuring(self, now_s: float, clear: bool) -> None:
        if self.stop_requested:
            self._begin_stop(now_s)
            return
        done, problem = self.supervisor.configure(now_s)
        if problem:
            self.fault(problem)
        elif done and self.top_state == "CONFIGURING":
            self.robot.configured()  # type: ignore[attr-defined]
            self.event("configured", limits={str(k): {p.name: v for p, v in vs}
                                             for k, vs in safety.node_limits(self.cfg).items()})
            # setpoints start from the measured state: no jump on enable
            self.hold_at_measured()
            self.holding = False
            self.supervisor.start_enable(now_s)

    def _tick_enabling(self, now_s: float, clear: bool) -> None:
        done, problem = self.supervisor.enable(now_s)
        if problem:
            self.fault(problem)
        elif done:
            self.robot.enabled()  # type: ignore[attr-defined]
            self.event("enabled")
            self._start_prepare(now_s)

    def _tick_preparing(self, now_s: float, clear: bool) -> None:
        if self._prepare_done(now_s):
            self.robot.prepared()  # type: ignore[attr-defined]
            self.event("ready", q_deg=self.q_deg())

    def _tick_idle(self, now_s: float, clear: bool) -> None:
        if not self.watch.check(now_s):
            return
        if self.stop_requested:
            self._abort_goals("stop requested")
            self._begin_stop(now_s)
        elif self.goals:
            self._next_goal(now_s)

    def _tick_executing(self, now_s: float, clear: bool) -> None:
        if not self.watch.check(now_s):
            return
        ex = self._exec
        if ex is None:
            self._next_goal(now_s)
            return
        if self.stop_requested and ex.can_stop():  # between joint moves: the goal is not reached
            self._end_goal(ex, "aborted", "stop requested")
            self._abort_goals("stop requested")
            self._next_goal(now_s)
            return
        ex.tick(now_s)
        if ex.outcome is not None and self._exec is ex:
            self._end_goal(ex, ex.outcome, ex.error)
            self._next_goal(now_s)

    def _tick_stopping(self, now_s: float, clear: bool) -> None:  # no health check: it ends, bounded
        done, late = self.supervisor.disable(now_s)
        if not done:
            return
        if late:
            self.nodes_not_disabled = late
            self.event("nodes_not_disabled", level="warning", nodes=late)
        self.robot.stopped()  # type: ignore[attr-defined]
        self.event("stopped", q_deg=self.q_deg(), all_locked=self.all_locked())

    def _tick_stopped(self, now_s: float, clear: bool) -> None:
        pass

    def _tick_fault(self, now_s: float, clear: bool) -> None:
        self.hold_at_measured()
        if clear:
            self._clear(now_s)

    def _begin_stop(self, now_s: float) -> None:
        # nodes go back to PRE_OPERATIONAL and hold; no watchdog trips when the host leaves
        self._abort_goals("stop requested")  # (a stop before the robot was ready: nothing ran)
        self.robot.stop()  # type: ignore[attr-defined]
        self.supervisor.start_disable(now_s)

    def _clear(self, now_s: float) -> None:
        """Clear faults and start over from the handshake: every node is identified again and
        its limits rewritten (it may have rebooted), then enabled from the measured state."""
        self.event("clear_faults", reason_was=self.fault_reason)
        self.supervisor.clear(now_s)
        self.fault_reason = None
        self._abort_goals("cleared after a fault")
        self.robot.clear()  # type: ignore[attr-defined]

    # -- start-up: lock every tendon that is not locked --------------------------------------
    def _start_prepare(self, now_s: float) -> None:
        """Every group below its lock tension is locked again at its programmed tension. Joints
        that could have moved meanwhile become uncertain: a group found below its engage
        tension (free), an estimate off its teeth (a fault or clear mid-move). Such a joint, when
        it is the only one free in its chain, is first turned to the tooth nearest its guess, so
        the rings mesh instead of sitting tooth on tooth."""
        self._prepare = {}
        self._align: dict[str, tuple[TendonGroupConfig, Any, float, float]] = {}
        for c in self.cfg.chains:
            unlocked = [g for g in c.groups if self.tension(g) < g.lock_tension_min_n]
            for g in c.groups:
                tension = self.tension(g)
                if g not in unlocked:
                    off = [j for j in g.joints if self.estimate.off_tooth_rad(c.name, j) > 1e-6]
                    if off:  # locked, so on some tooth; which one, the estimate cannot say
                        self.doubt(c.name, off, "found locked at start-up with an angle off its teeth: its tooth "
                                   "is a guess", now_s)
                    if off or any(self.joints[(c.name, j)].state != "LOCKED" for j in g.joints):  # type: ignore[attr-defined]
                        self.commit_lock(c, g, now_s)  # (e.g. a fault struck before the release took hold)
                    self.watch.verified.add(g.name)
                    continue
                if tension < g.engage_tension_n:
                    self.doubt(c.name, g.joints, f"found free at start-up (tendon at {tension:.1f} N): it could have "
                               f"moved", now_s)
                for j in g.joints:
                    jm = self.joints[(c.name, j)]
                    if jm.state in ("LOCKED", "LOOSENING", "LOCKING"):  # type: ignore[attr-defined]
                        jm.found_free()  # type: ignore[attr-defined]
                    if self.estimate.off_tooth_rad(c.name, j) > 1e-6:
                        self.doubt(c.name, [j], "locked at start-up from an angle off its teeth (a fault or clear "
                                   "mid-move?): its angle is dead-reckoned", now_s)
                drv = self.tendons[g.name]
                if (not drv.slack and drv.target_tension_n < g.lock_tension_min_n
                        and any(not self.estimate.known(c.name, j) for j in g.joints)):
                    # a ring that may sit off its tooth cams home only against what the shaft holds:
                    # locked soft it can hang on its flanks, chattering at engage, never settling
                    self.event("lock_firmer_at_start", level="warning", chain=c.name, group=g.name,
                               programmed_n=drv.target_tension_n, tension_n=g.lock_tension_min_n)
                    drv.target_tension_n = g.lock_tension_min_n
                self.event("locking_at_start", chain=c.name, group=g.name, tension_n=tension)
                j = g.joints[0]
                others_hold = all(self.why_group_not_holding(c, o) is None for o in c.groups if o.name != g.name)
                if (len(unlocked) == 1 and others_hold and not g.is_multi_joint
                        and tension < self.cfg.safety.free_tension_n and self.estimate.off_tooth_rad(c.name, j) > 1e-6):
                    self._start_align(c, g, now_s)
                else:
                    self.lock_group(c, g, now_s)
                    self._prepare[g.name] = (c, g)
        self._phase_start_s = now_s

    def _start_align(self, c: ChainConfig, g: TendonGroupConfig, now_s: float) -> None:
        from .moves import shaft_limits
        from .trajectory import Move

        j = g.joints[0]
        q = self.estimate.q_rad[c.name][j - 1]
        d = round(q / c.tooth_rad) * c.tooth_rad - q
        start = self.shaft_angle(c)
        self.shaft_cmd_rad[c.name] = start
        jm = self.joints[(c.name, j)]
        if jm.state == "FREE":  # type: ignore[attr-defined]  # (still ROTATING if a fault struck mid-turn)
            jm.rotate()  # type: ignore[attr-defined]
        self._align[c.name] = (g, Move(start, start + d, shaft_limits(c), now_s), start, q)
        self.event("aligning_at_start", chain=c.name, joint=j, delta_deg=round(math.degrees(d), 4))

    def _tick_align(self, now_s: float) -> bool:
        """Advance the start-up alignments; False when one faulted."""
        for name, (g, mv, start, q0) in list(self._align.items()):
            c = self.cfg.chain(name)
            self.shaft_cmd_rad[name] = mv.position_at(now_s)
            measured = self.shaft_angle(c)
            self.estimate.q_rad[name][g.joints[0] - 1] = q0 + (measured - start)
            settled = mv.done(now_s) and self.last_shaft_sent.get(name) == mv.target
            if settled and abs(measured - mv.target) <= c.shaft.position_tolerance_rad:
                del self._align[name]
                self.lock_group(c, g, now_s)
                self._prepare[g.name] = (c, g)
            elif now_s - self._phase_start_s > mv.duration_s + self.cfg.safety.rotate_timeout_s:
                self.fault(f"chain {name!r} joint {g.joints[0]}: shaft did not reach the nearest tooth at start-up "
                           f"(at {math.degrees(measured):.2f}°)")
                return False
        return True

    def _prepare_done(self, now_s: float) -> bool:
        if not self._tick_align(now_s):
            return False
        for name, (c, g) in list(self._prepare.items()):
            progress = self.advance_lock(c, g, now_s, self._phase_start_s)
            if progress == "locked":
                del self._prepare[name]
                self.commit_lock(c, g, now_s)
            elif progress not in PENDING:
                self.fault(f"did not lock at start-up: {progress}")
                return False
        return not self._prepare and not self._align

    # -- goals -------------------------------------------------------------------------------
    def _abort_goals(self, why: str) -> None:
        """Every queued goal is dropped, and counted."""
        dropped = list(self.goals)
        if dropped:
            self.goals_aborted += len(dropped)
            self.event("goals_aborted", level="warning", why=why, where=[g.where for g in dropped])
            for g in dropped:
                self.goal_records.append({"kind": goal_kind(g), "where": g.where, "outcome": "aborted", "error": why})
        self.goals.clear()

    def _next_goal(self, now_s: float) -> None:
        while self.goals:
            if self.stop_requested:
                self._abort_goals("stop requested")
                break
            goal = self.goals.pop(0)
            ex = executor_for(self, goal)
            self._apply_load(goal)
            self.robot.trigger(begin_trigger(ex.state))  # type: ignore[attr-defined]
            self._exec = ex
            ex.start(now_s)
            if self._exec is not ex:  # it faulted at once
                return
            if ex.outcome is None:
                return
            if ex.outcome == "refused":
                self.event("goal_refused", level="error", where=ex.where, error=ex.error)
            self._end_goal(ex, ex.outcome, ex.error)
        self._exec = None
        if self.top_state == "EXECUTING":
            self.robot.finish()  # type: ignore[attr-defined]

    def _end_goal(self, ex: Executor, outcome: str, error: str | None) -> None:
        self._exec = None
        if outcome in ("done", "failed"):
            for chain, joints in ex.needed.items():
                self._needed.setdefault(chain, set()).update(joints)
        record = {"kind": goal_kind(ex.goal), "where": ex.where, "outcome": outcome}
        if error:
            record["error"] = error
        record.update(ex.fields())
        self.goal_records.append(record)
        if outcome == "done":
            self.goals_done += 1
            self.event("goal_done", where=ex.where, q_deg=self.q_deg())
        elif outcome == "aborted":
            self.goals_aborted += 1
            self.event("goals_aborted", level="warning", why=error, where=[ex.where])
        else:
            self.goals_failed += 1
            if outcome == "failed":  # a refusal was said at the start (goal_refused)
                self.event("goal_failed", level="error", where=ex.where, error=error)

    def _apply_load(self, goal: Any) -> None:
        load = getattr(goal, "load", KEEP_LOAD)
        if load is KEEP_LOAD:
            return
        chain = load.chain if load is not None else getattr(goal, "chain", None)
        if load is None:
            if chain is None:
                self.declared_load.clear()
            else:
                self.declared_load.pop(chain, None)
        else:
            self.declared_load[load.chain] = load

    def movers(self) -> list:
        """The joint moves in progress (``moves.JointMover``; one per chain at most)."""
        movers = getattr(self._exec, "movers", None)
        return movers() if movers is not None else []

    def mover_on(self, chain: str):
        """The joint move in progress on this chain, if any."""
        return next((m for m in self.movers() if m.move.chain == chain), None)

    def enter_phase(self, kind: str, phase: str) -> None:
        self.robot.trigger(phase_trigger(kind, phase))  # type: ignore[attr-defined]

    # -- what the parts share -----------------------------------------------------------------
    def tension(self, g: TendonGroupConfig) -> float:
        return float(self.nodes[g.node_id].status.get("tension_n", 0.0))

    def tendon_position(self, g: TendonGroupConfig) -> float | None:
        pos = self.nodes[g.node_id].status.get("position_mm")
        return None if pos is None else float(pos)

    def shaft_angle(self, chain: ChainConfig) -> float:
        return float(self.nodes[chain.shaft.node_id].status.get("angle_rad", 0.0))

    def shaft_torque(self, chain: ChainConfig) -> float:
        """The torque the shaft node measures (N·mm, signed along +q)."""
        return float(self.nodes[chain.shaft.node_id].status.get("torque_nmm", 0.0))

    def programmed_tensions(self) -> dict[str, float]:
        """Group → the tension it is programmed to hold (0 for a slack group)."""
        return {n: (0.0 if d.slack else d.target_tension_n) for n, d in self.tendons.items()}

    def programmed_tensions_or_slack(self) -> dict[str, float | str]:
        return {n: ("slack" if d.slack else d.target_tension_n) for n, d in self.tendons.items()}

    def holding_groups(self, chain: ChainConfig) -> set[str]:
        """The chain's groups whose rings are meshed (any programmed tension; not slack)."""
        return {g.name for g in chain.groups if not self.tendons[g.name].slack}

    def why_load_unchecked(self, chain: ChainConfig) -> str | None:
        """Why a declared load on the chain cannot be checked now (it needs every joint's angle)."""
        if chain.name not in self.declared_load:
            return None
        why = self.estimate.why_uncertain(chain.name, range(1, chain.n_joints + 1))
        return None if why is None else f"chain {chain.name!r}: the declared load cannot be checked: {why}"

    def why_moves_refused(self, chain: ChainConfig, moves: list) -> str | None:
        """Why a plan may not run as programmed: every group but the moving one must hold."""
        return moves_hold_problem(chain, moves, self.programmed_tensions_or_slack())

    def why_group_not_holding(self, chain: ChainConfig, g: TendonGroupConfig) -> str | None:
        """Why a group does not count as locked while another joint of its chain moves (None: it holds)."""
        why = programmed_hold_problem(g, self.programmed_tensions_or_slack()[g.name])
        if why:
            return why
        t = self.tension(g)
        if t < g.lock_tension_min_n - 2.0 * tension_tolerance_n(self.tendons[g.name]):  # (a lock settles within 1 %)
            return f"group {g.name!r} is not locked (tension {t:.1f} N < {g.lock_tension_min_n:g} N)"
        if self.watch.overloaded(g):
            # a tipping ring may be lifted clear of its teeth: releasing another joint would
            # leave two free and the shaft would turn the wrong one
            return f"group {g.name!r} has a ring tipping under a load (tension {t:.1f} N)"
        return None

    def release_group(self, chain: ChainConfig, g: TendonGroupConfig, now_s: float) -> None:
        self.watch.restart(g)
        self.tendons[g.name].start_release(now_s, self.tendon_position(g))
        # (a slack group's joints are free already)
        fire_group(self._group_joints[g.name], "release", only_from=("LOCKED",))

    def lock_group(self, chain: ChainConfig, g: TendonGroupConfig, now_s: float) -> None:
        self.watch.restart(g)
        self.tendons[g.name].start_lock(now_s, self.tension(g))
        fire_group(self._group_joints[g.name], "lock", only_from=UNLOCKED)

    def advance_lock(self, chain: ChainConfig, g: TendonGroupConfig, now_s: float, since_s: float) -> str:
        """One tick of a lock begun at ``since_s`` (``locking.Locking``): one of ``locking.PENDING``,
        "locked", or a reason to fault."""
        return self.locking.advance(chain, g, now_s, since_s)

    def adopt(self, chain: str, q_rad: dict[int, float], by: str, now_s: float) -> None:
        """Joints are known again, at these angles (someone looked, or a measured tip located them)."""
        for j, q in sorted(q_rad.items()):
            self.estimate.trust(chain, j, q)
            self.estimate.in_motion.discard((chain, j))
        self.event("joint_known", chain=chain, joints=sorted(q_rad), by=by,
                   q_deg=[round(math.degrees(q_rad[j]) % 360.0, 6) for j in sorted(q_rad)])
        self.journal(by)

    def geometry(self, chain: ChainConfig):
        from .overload import _geometry

        return _geometry(chain)

    def doubt(self, chain: str, joints, reason: str, now_s: float) -> list[int]:
        """Make joints uncertain, say so, and journal it."""
        newly = self.estimate.doubt(chain, joints, reason, now_s)
        if newly:
            self.event("joint_uncertain", level="warning", chain=chain, joints=newly, reason=reason)
            self.journal("uncertain")
        return newly

    def commit_lock(self, chain: ChainConfig, g: TendonGroupConfig, now_s: float) -> dict[int, int]:
        """The group's joints are locked: their estimates snap to a tooth, and the step is committed."""
        self.watch.verified.add(g.name)
        teeth: dict[int, int] = {}
        for j in g.joints:
            teeth[j] = self.estimate.snap(chain.name, j)
            self.estimate.in_motion.discard((chain.name, j))
        joints = self._group_joints[g.name]
        fire_group(joints, "lock", only_from=UNLOCKED)
        fire_group(joints, "locked", only_from=("LOCKING",))
        self.event("joint_locked", chain=chain.name, joints=list(g.joints), group=g.name, state="LOCKED",
                   teeth=teeth, tension_n=round(self.tension(g), 2))
        self.journal("committed")
        self.event("committed", q_deg=self.q_deg())
        return teeth

    # -- the journal -----------------------------------------------------------------------------
    def journal(self, why: str) -> int:
        """Queue a journal record of the estimate now; its sequence number."""
        self._journal_seq += 1
        body = self.estimate.journal_body(round(self._now_s, 6))
        body["why"] = why
        self._journal_out.append((self._journal_seq, body))
        return self._journal_seq

    def journal_durable(self, seq: int) -> bool:
        return not self.journal_required or self._journal_acked >= seq

    def journal_problem(self) -> str | None:
        return self._journal_problem

    # -- out ------------------------------------------------------------------------------------
    def _setpoint_frames(self) -> list[Frame]:
        top = self.top_state
        if top in ("CONNECTING", "CONFIGURING", "STOPPED"):
            return []
        if top == "ENABLING" and all(d.position_mm is None for d in self.tendons.values()):
            return []
        now_s = self._now_s
        for d in self.tendons.values():
            if d.ramp is not None:
                d.sample(now_s)
        shaft_mode = [self._shaft_mode(c) for c in self.cfg.chains]
        for c, mode in zip(self.cfg.chains, shaft_mode):  # invariant 1 first, so every frame of the tick agrees on the mode
            shaft = self.shaft_cmd_rad.get(c.name)
            if (shaft is not None and mode in (Mode.POSITION, Mode.TORQUE_LIMITED)
                    and shaft != self.last_shaft_sent.get(c.name, shaft) and not safety.shaft_may_turn(c, self.joints)):
                self.fault(f"chain {c.name!r}: shaft commanded to turn while not exactly one single-joint "
                           f"group is free and rotating (invariant 1)")
                shaft_mode = [Mode.HOLD] * len(shaft_mode)
        out = []
        again = self._setpoint_frames_cache.again
        counter = self._counter
        self._counter = (counter + 1) & 0xFF
        holding = self.holding
        for (c, lanes, shaft_mon), mode in zip(self._setpoint_lanes, shaft_mode):
            for g, node_id, drv in lanes:
                cmd = drv.position_mm
                if cmd is None:
                    continue
                tmode = Mode.HOLD if holding else drv.mode
                setpoint = (cmd, tmode, drv.tension_n if tmode == Mode.TENSION else 0.0)
                out.append(again(node_id, setpoint, counter) or self._tendon_frame(g, setpoint, counter))
            if mode == Mode.HOLD:  # the value only has to be near the motor (the node checks jumps)
                measured = shaft_mon.status.get("angle_rad")
                if measured is not None:
                    self.shaft_cmd_rad[c.name] = float(measured)
            shaft = self.shaft_cmd_rad.get(c.name)
            if shaft is None:
                continue
            self.last_shaft_sent[c.name] = shaft
            torque = float(round(self.shaft_torque_limit_nmm[c.name])) if mode == Mode.TORQUE_LIMITED else 0.0
            setpoint = (shaft, mode, torque)
            f = again(shaft_mon.node_id, setpoint, counter)
            if f is None:
                f = encode("ShaftSetpoint", shaft_mon.node_id, angle_rad=round(shaft, 5), mode=int(mode), counter=counter,
                           torque_limit_nmm=torque)
                self._setpoint_frames_cache.remember(shaft_mon.node_id, setpoint, f)
            out.append(f)
        return out

    def _tendon_frame(self, g: TendonGroupConfig, setpoint: tuple[float, Mode, float], counter: int) -> Frame:
        """A group's TendonSetpoint: (commanded position, mode, tension) within invariant 2."""
        cmd, mode, tension = setpoint
        safe = safety.clamp_tendon_position_mm(g, cmd)
        f = encode("TendonSetpoint", g.node_id, position_mm=round(safe, 3), mode=int(mode), counter=counter,
                   tension_n=round(tension, 2) if mode == Mode.TENSION else 0.0)
        if safe != cmd:  # counted and said every tick it is clamped: never sent again from memory
            self.stats["clamped_setpoints"] += 1
            self.event("setpoint_clamped", level="warning", group=g.name, asked_mm=cmd, sent_mm=safe)
        else:
            self._setpoint_frames_cache.remember(g.node_id, setpoint, f)
        return f

    def _shaft_mode(self, chain: ChainConfig) -> Mode:
        """POSITION only while a joint of the chain is rotating; otherwise HOLD: the motor keeps
        where it is, so a relock camming its ring onto a tooth (which back-drives the motor) never
        leaves the motor fighting a stale target against locked joints."""
        if self.holding:
            return Mode.HOLD
        rotating = any(m.state == "ROTATING" for m in self._chain_joints[chain.name])  # type: ignore[attr-defined]
        if not rotating:
            return Mode.HOLD
        return Mode.TORQUE_LIMITED if chain.name in self.shaft_torque_limit_nmm else Mode.POSITION

    def event(self, event: str, level: str = "info", **fields: Any) -> None:
        self._events.append({"t": round(self._now_s, 6), "event": event, "level": level, **fields})

