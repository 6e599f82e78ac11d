"""The deterministic core: ``Controller.step(now_s, frames_in) -> frames_out``.

It reads no clock, never sleeps and does no I/O: the same config, goals and frames give the same
frames out. Events (for the log) and journal records are collected and drained by the shell.

The controller orchestrates — ingest → machine → stream — and the parts do the work, each with
the robot's narrow handle (``robot.py``), never the controller:

- ``nodes.py``         node supervision: handshake, Identify, limits, enable, health, stop
- ``startup.py``       every tendon locked before IDLE (after a clear too)
- ``goals/``           one module a goal kind: its executor runs as the child state of EXECUTING
- ``moves.py``         one joint move: release → rotate → lock → verify (``locking.py``: a lock's end)
- ``tendon_watch.py``  the tendons' health and the lever model, detective, every tick
- ``setpoint_frames.py`` one setpoint a node a tick, invariant 1 first
- ``states.py``        the robot's hierarchical machine and the joints' machine
"""

from __future__ import annotations

from typing import Any

from firmware_protocol import DecodeMemo, Frame, ProtocolError, encode
from plc_ctrl.config import ChainConfig, RobotConfig, TendonGroupConfig

from . import safety
from .estimate import Estimate
from .goals.base import Executor
from .goals.common import goal_kind
from .goals.registry import executor_for
from .locking import Locking
from .nodes import HostStall, NodeMonitor, NodeSupervisor
from .recent import Recent
from .robot import Robot
from .setpoint_frames import SetpointStream
from .startup import Startup
from .states import JointModel, RobotModel, begin_trigger, make_joint_machine, make_robot_machine, phase_trigger
from .tendon_watch import TendonWatch

__all__ = ["Controller", "NodeMonitor"]

# Goal records kept: the newest 10 000 (plcd runs for weeks; the soak ends ~3000 goals per 10^6
# ticks). A shipped task has at most 11 goals and a test 48, so a one-shot run reports all of its
# goals; the event log has every goal's end (goal_done, goal_failed, goal_refused, goals_aborted).
GOAL_RECORDS_KEPT = 10_000


class Controller:
    def __init__(self, cfg: RobotConfig, q_rad: dict[str, list[float]] | None = None,
                 clear_node_faults_at_start: bool = False, *, estimate: Estimate | None = None,
                 journal_required: bool = False, plan_in_tick: bool = True):
        self.cfg = cfg
        self.machine = RobotModel()
        make_robot_machine(self.machine)
        self.joints: dict[tuple[str, int], JointModel] = {
            (c.name, j): JointModel(c.name, j) for c in cfg.chains for j in range(1, c.n_joints + 1)}
        make_joint_machine(list(self.joints.values()))
        chain_joints = {c.name: [self.joints[(c.name, j)] for j in range(1, c.n_joints + 1)] for c in cfg.chains}
        self.supervisor = NodeSupervisor(cfg, self.event, clear_node_faults_at_start)
        self.nodes: dict[int, NodeMonitor] = self.supervisor.nodes
        self.r = self.robot = Robot(
            cfg, self.nodes, estimate if estimate is not None else Estimate(cfg, q_rad), self.joints,
            fault=self.fault, enter_phase=self.enter_phase, movers=self.movers, top_state=lambda: self.top_state,
            plan_in_tick=plan_in_tick, journal_required=journal_required)
        self.r.watch = TendonWatch(self.r)
        self.r.locking = Locking(self.r)
        self.stats = self.r.stats
        self.stats.update({"ticks": 0, "protocol_errors": 0, "unknown_nodes": 0, "clamped_setpoints": 0,
                           "frames_in": 0, "frames_out": 0, "overloads": 0, "stale_frames": 0,
                           "implausible_samples": 0})
        self.startup = Startup(self.r)
        self.stream = SetpointStream(cfg, self.r, chain_joints)
        self._group_of_node: dict[int, tuple[ChainConfig, TendonGroupConfig]] = {
            g.node_id: (c, g) for c in cfg.chains for g in c.groups}
        self._chain_of_shaft = {c.shaft.node_id: c for c in cfg.chains}
        self._decode = DecodeMemo()  # a still node sends the same 256 status frames over and over

        self.goals: list[Any] = []
        self._exec: Executor | None = None
        self.goal_records: Recent[dict[str, Any]] = Recent(GOAL_RECORDS_KEPT)
        self._needed: dict[str, set[int]] = {}  # chain → joints the goals that ran relied on
        self._clear_requested = False
        self._estop_requested = False
        self.fault_reason: str | None = None
        self.nodes_not_disabled: list[str] = []  # at stop: still OPERATIONAL (their watchdogs will trip)
        self.goals_done = 0
        self.goals_failed = 0
        self.goals_aborted = 0
        self._now_s = 0.0
        self.stall = HostStall(cfg, self.event)

    # -- inputs from the shell (between ticks) --------------------------------------------
    def submit(self, goals: list[Any]) -> None:
        self.goals.extend(goals)

    def request_stop(self) -> None:
        """Finish the joint move in progress (teeth must mesh on a tooth), drop the rest, stop."""
        self.r.stop_requested = True

    def request_clear_faults(self) -> None:
        self._clear_requested = True

    def request_estop(self) -> None:
        self._estop_requested = True

    def ack_journal(self, durable_seq: int, problem: str | None = None) -> None:
        """The shell's word on the journal: every record up to ``durable_seq`` is on disk."""
        self.r.ack_journal(durable_seq, problem)

    # -- what the shell reads (the robot's state through its handle: ``controller.robot``) ------
    @property
    def state(self) -> str:
        return self.machine.state  # type: ignore[attr-defined]

    @property
    def top_state(self) -> str:
        return self.machine.top

    @property
    def busy(self) -> bool:
        return bool(self.goals) or self._exec is not None

    @property
    def stop_requested(self) -> bool:
        return self.r.stop_requested

    @property
    def estimate(self) -> Estimate:
        return self.r.estimate

    @property
    def q_rad(self) -> dict[str, list[float]]:
        return self.r.estimate.q_rad

    @property
    def plan_in_tick(self) -> bool:
        return self.r.plan_in_tick

    @property
    def journal_required(self) -> bool:
        return self.r.journal_required

    def drain_events(self) -> list[dict[str, Any]]:
        ev, self.r.events = self.r.events, []
        return ev

    def drain_journal(self) -> list[tuple[int, dict[str, Any]]]:
        out, self.r.journal_out = self.r.journal_out, []
        return out

    def joint_history(self) -> dict[str, dict[int, list[str]]]:
        out: dict[str, dict[int, list[str]]] = {}
        for (chain, j), m in self.joints.items():
            out.setdefault(chain, {})[j] = list(m.history)
        return out

    def records_dropped(self) -> dict[str, int]:
        """How many of the oldest goal records and states the windows dropped (0: the lists are whole)."""
        return {"goals": self.goal_records.dropped, "robot_states": self.machine.history.dropped,
                "joint_states": sum(m.history.dropped for m in self.joints.values())}

    def q_deg(self) -> dict[str, list[float]]:
        return self.r.estimate.q_deg()

    def all_locked(self) -> bool:
        return all(m.state == "LOCKED" for m in self.joints.values())  # type: ignore[attr-defined]

    def needed_uncertain(self) -> dict[str, list[int]]:
        """Per chain, the joints a goal that ran relied on (moved, set, located) that are uncertain now."""
        needed: dict[str, set[int]] = {c.name: set() for c in self.cfg.chains}
        for chain, joints in self._needed.items():
            needed[chain] |= joints
        return {c: sorted(j for j in js if not self.r.estimate.known(c, j)) for c, js in needed.items()}

    def tension_report(self) -> dict[str, float]:
        return {g.name: round(self.r.tension(g), 2) for g in self.cfg.groups}

    # -- the tick ----------------------------------------------------------------------------
    def step(self, now_s: float, frames_in: list[Frame]) -> list[Frame]:
        if self.stats["ticks"]:
            self.stall.between_ticks(self._now_s, now_s)
        self._now_s = self.r.now_s = now_s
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
        out.extend(self.stream.frames(self.top_state, now_s))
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
            if owner is None and not self.supervisor.plausible_shaft(mon, signals, now_s, self._chain_of_shaft[mon.node_id]):
                self.stats["implausible_samples"] += 1
                return
            if not mon.on_status(now_s, signals):
                self.stats["stale_frames"] += 1
                return
            if owner is not None:
                self.r.watch.on_sample(owner[1], float(signals["tension_n"]), float(signals["position_mm"]))
        # frames from other hosts (setpoints, commands) are not ours to act on

    # -- faults ------------------------------------------------------------------------------
    def fault(self, reason: str, goal_outcome: str = "failed") -> None:
        """Latch FAULT: hold everything at the measured state, end the goal in progress
        (``goal_outcome``: "aborted" when the shell cuts the session off, as a lockstep run's time
        limit does — the goal did not fail, it was not let finish) and drop the queued ones."""
        if self.top_state == "FAULT":
            return
        reason = self.stall.blame(reason, self._now_s)
        self.fault_reason = reason
        prev = self.state
        self.machine.fault()  # type: ignore[attr-defined]
        self.r.holding = True
        self.r.locking.drop()
        self.r.shaft_torque_limit_nmm.clear()  # a held shaft is back at its configured limit
        self.hold_at_measured()
        if self._exec is not None:
            self._exec.on_fault(self._now_s)
            self._end_goal(self._exec, goal_outcome, reason)
        self.event("fault", level="error", reason=reason, previous_state=prev)
        # a fault ends the task: after a clear nothing resumes by itself
        self._abort_goals("fault" if goal_outcome == "failed" else reason)

    def hold_at_measured(self) -> None:
        for c in self.cfg.chains:
            for g in c.groups:
                pos = self.nodes[g.node_id].status.get("position_mm")
                if pos is not None:
                    self.r.tendons[g.name].hold(float(pos))
            ang = self.nodes[c.shaft.node_id].status.get("angle_rad")
            if ang is not None:
                self.r.shaft_cmd_rad[c.name] = float(ang)

    # -- the robot-level machine -------------------------------------------------------------
    def _update(self, now_s: float, clear: bool) -> None:
        self.r.watch.observe(now_s)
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
        elif self.r.stop_requested:
            self._begin_stop(now_s)
        elif ready:
            self.machine.connected()  # type: ignore[attr-defined]
            self.event("connected", nodes=sorted(self.nodes))
            self.supervisor.start_configure(now_s)

    def _tick_configuring(self, now_s: float, clear: bool) -> None:
        if self.r.stop_requested:
            self._begin_stop(now_s)
            return
        done, problem = self.supervisor.configure(now_s)
        if problem:
            self.fault(problem)
        elif done and self.top_state == "CONFIGURING":
            self.machine.configured()  # type: ignore[attr-defined]
            self.event("configured", limits={str(k): {p.name: v for p, v in vs}
                                             for k, vs in safety.node_limits(self.cfg).items()})
            # setpoints start from the measured state: no jump on enable
            self.hold_at_measured()
            self.r.holding = False
            self.supervisor.start_enable(now_s)

    def _tick_enabling(self, now_s: float, clear: bool) -> None:
        done, problem = self.supervisor.enable(now_s)
        if problem:
            self.fault(problem)
        elif done:
            self.machine.enabled()  # type: ignore[attr-defined]
            self.event("enabled")
            self.startup.start(now_s)

    def _tick_preparing(self, now_s: float, clear: bool) -> None:
        if self.startup.done(now_s):
            self.machine.prepared()  # type: ignore[attr-defined]
            self.event("ready", q_deg=self.q_deg())

    def _tick_idle(self, now_s: float, clear: bool) -> None:
        if not self.r.watch.check(now_s):
            return
        if self.r.stop_requested:
            self._abort_goals("stop requested")
            self._begin_stop(now_s)
        elif self.goals:
            self._next_goal(now_s)

    def _tick_executing(self, now_s: float, clear: bool) -> None:
        if not self.r.watch.check(now_s):
            return
        ex = self._exec
        if ex is None:
            self._next_goal(now_s)
            return
        if self.r.stop_requested and ex.can_stop():  # between joint moves: the goal is not reached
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
        self.machine.stopped()  # type: ignore[attr-defined]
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
        self.machine.stop()  # type: ignore[attr-defined]
        self.supervisor.start_disable(now_s)

    def _clear(self, now_s: float) -> None:
        """Clear faults and start over from the handshake: every node is identified again and
        its limits rewritten (it may have rebooted), then enabled from the measured state."""
        self.event("clear_faults", reason_was=self.fault_reason)
        self.supervisor.clear(now_s)
        self.fault_reason = None
        self._abort_goals("cleared after a fault")
        self.machine.clear()  # type: ignore[attr-defined]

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
            if self.r.stop_requested:
                self._abort_goals("stop requested")
                break
            goal = self.goals.pop(0)
            ex = executor_for(self.r, goal)
            self.r.apply_load(goal)
            self.machine.trigger(begin_trigger(ex.state))  # type: ignore[attr-defined]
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
            self.machine.finish()  # type: ignore[attr-defined]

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

    def movers(self) -> list:
        """The joint moves in progress (``moves.JointMover``; one per chain at most)."""
        return self._exec.movers() if self._exec is not None else []

    def enter_phase(self, kind: str, phase: str) -> None:
        self.machine.trigger(phase_trigger(kind, phase))  # type: ignore[attr-defined]

    def event(self, event: str, level: str = "info", **fields: Any) -> None:
        self.r.event(event, level, **fields)
