"""What the daemon wires around the Controller: bus ports, sim, event log, journal, results.

``Session`` is shared by the lockstep harness (virtual clock, as fast as the CPU allows) and the
real-time loop (monotonic clock, absolute deadlines). Both call ``tick(now_s)``:
sim reads and steps → host reads → Controller.step → host writes.

Every input the shell gives the controller between ticks goes through the Session (``submit``,
``request_stop``, ``request_clear_faults``, ``request_estop``, and the journal's acknowledgements),
and its ``taps`` hear each one and each tick's frames in and out: a recording is a tap
(``io/record.py``), not methods swapped at run time.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Protocol

import numpy as np

from firmware_protocol import Frame
from plc_ctrl.config import RobotConfig
from plc_ctrl.control.controller import Controller
from plc_ctrl.control.estimate import Estimate
from plc_ctrl.control.goals.common import Goal
from plc_ctrl.io.bus import BusPort, new_virtual_channel, open_bus
from plc_ctrl.io.eventlog import EventLog
from plc_ctrl.io.exchange import Exchange, ExchangeBus, ExchangePort
from plc_ctrl.io.journal import JOURNAL_NAME, JournalWriter, check_fits, read_journal
from plc_ctrl.io.ports import Port
from plc_ctrl.sim import SimRobot

TickHook = Callable[["Session", float, list[Frame]], None]

MAX_SIM_S = 600.0  # a lockstep run gives up after this much simulated time (plcd --max-sim-s)
PROGRESS_EVERY_S = 5.0  # wall seconds between the progress lines of a long lockstep run


class SessionTap(Protocol):
    """What a tap hears: each input to the controller (before the tick it precedes), each tick."""

    def on_input(self, call: str, args: tuple) -> None: ...

    def on_tick(self, now_s: float, frames_in: list[Frame], frames_out: list[Frame]) -> None: ...


def starting_estimate(cfg: RobotConfig, state_dir: Path | None) -> tuple[Estimate, list[str]]:
    """What a session starts from: the journal's angles and doubts (and doubt for any joint whose
    move it shows begun), or the config's initial angles; with notes for the operator. A journal
    of another robot or shape is refused (JournalError), never replaced."""
    estimate, notes = Estimate(cfg), []
    j = read_journal(state_dir) if state_dir is not None else None
    if j is None:
        return estimate, notes
    assert state_dir is not None
    check_fits(j, cfg.name, {c.name: c.n_joints for c in cfg.chains}, state_dir / JOURNAL_NAME)
    for chain, qd in j.q_deg.items():
        estimate.q_rad[chain] = [math.radians(x) for x in qd]
    for chain, joints in j.uncertain.items():
        for joint, d in joints.items():
            estimate.doubt(chain, [joint], d["reason"], 0.0)
    for chain, joints in j.in_motion.items():
        estimate.in_motion.update((chain, joint) for joint in joints)
        estimate.doubt(chain, joints, "restart: the journal shows a move of this joint that was not verified", 0.0)
        notes.append(f"journal shows a move that did not finish: chain {chain!r} joint(s) {joints}; "
                     f"the estimate of those joints is uncertain until verified (set_estimate or locate)")
    return estimate, notes


@dataclass
class SessionOptions:
    sim: bool = True
    interface: str = "virtual"
    channel: str | None = None
    state_dir: Path | None = None
    log: EventLog | None = None
    sim_protocol_version: tuple[int, int] | None = None
    wrap_host_bus: Callable[[Any], Any] | None = None  # e.g. a fault-injecting wrapper
    # "auto": a simulator on no named channel talks to the host in process (io/exchange.py);
    # "python-can": a virtual bus even then (the real-time daemon keeps the real bus stack)
    bus: str = "auto"
    scenario: Any = None  # plc_ctrl.sim.scenario.Scenario: bus faults, plant faults, loads, screws
    clear_node_faults_at_start: bool = False  # plcd --clear-faults
    # a simulated robot that kept its state (a restart against the same robot, in tests), and
    # how far its clock is ahead of this session's (the new host's clock starts at 0)
    sim_robot: Any = None
    sim_clock_offset_s: float = 0.0
    # a goal's planning (reach's IK, locate's search) may run in a tick only where no deadline is
    # at stake: lockstep. The real-time daemon takes the dry run's plan, or fails the goal.
    plan_in_tick: bool = True
    sim_scenario_elsewhere: bool = False  # the simulated robot runs in its own process: its plant's part is there


class Session:
    def __init__(self, cfg: RobotConfig, opts: SessionOptions):
        self.cfg = cfg
        self.opts = opts
        self.log = opts.log
        self.hooks: list[TickHook] = []
        self.taps: list[SessionTap] = []
        self._acked: tuple[int, str | None] = (0, None)
        self.now_s = 0.0
        self.notes: list[str] = []
        self.goals_submitted = 0  # every goal the shell gave the controller (the progress line's total)
        self.journal: JournalWriter | None = None
        self.synchronous_journal = False  # lockstep: every record is on disk before the next tick
        estimate = Estimate(cfg)
        if opts.state_dir is not None:
            estimate, self.notes = starting_estimate(cfg, opts.state_dir)
            self.journal = JournalWriter(opts.state_dir)
        q0 = estimate.q_rad
        self.controller = Controller(cfg, estimate=estimate, clear_node_faults_at_start=opts.clear_node_faults_at_start,
                                     journal_required=self.journal is not None, plan_in_tick=opts.plan_in_tick)
        if self.journal is not None:
            self.controller.robot.journal("session start")  # what this session starts from, doubts included

        self.sim: SimRobot | None = None
        if opts.sim_robot is not None:
            self.sim = opts.sim_robot
        elif opts.sim:
            kw = {} if opts.sim_protocol_version is None else {"protocol_version": opts.sim_protocol_version}
            self.sim = SimRobot(cfg, {k: np.array(v) for k, v in q0.items()}, **kw)
        bus_faults = opts.scenario.bus if opts.scenario is not None else ()
        self.sim_port, host = self._open_ports(wrapped=bool(bus_faults) or opts.wrap_host_bus is not None)
        self.fault_bus = None
        if opts.scenario is not None:
            from plc_ctrl.sim.faultbus import FaultBus
            from plc_ctrl.sim.scenario import apply_to_sim

            if self.sim is not None:
                apply_to_sim(opts.scenario, self.sim)
            elif not opts.sim_scenario_elsewhere:
                raise ValueError("a scenario needs the simulator (--sim)")
            if bus_faults:
                host = self.fault_bus = FaultBus(host, bus_faults, seed=opts.scenario.seed, clock=lambda: self.now_s)
        if opts.wrap_host_bus is not None:
            host = opts.wrap_host_bus(host)
        self.host_port: Port = host if isinstance(host, ExchangePort) else BusPort(host)
        for n in self.notes:
            self.log_event({"t": 0.0, "event": "journal_warning", "level": "warning", "message": n})

    def _open_ports(self, wrapped: bool) -> tuple[Port | None, Any]:
        """(the sim's port, the host's port or bus). A simulator on no named channel talks to the
        host through an in-process ``Exchange`` — to a python-can bus over it (``ExchangeBus``)
        when a wrapper needs one (``wrapped``: a scenario's bus faults, ``wrap_host_bus``).
        Otherwise python-can: hardware, a shared virtual channel, ``bus="python-can"``."""
        opts = self.opts
        if self.sim is not None and opts.channel is None and opts.bus != "python-can":
            ex = Exchange()
            return ex.sim, (ExchangeBus(ex.host) if wrapped else ex.host)
        channel = opts.channel or new_virtual_channel()
        sim_port = BusPort(open_bus("virtual", channel)) if self.sim is not None else None
        return sim_port, open_bus("virtual" if opts.sim else opts.interface, channel, self.cfg.bus.bitrate)

    # -- inputs (between ticks) ------------------------------------------------------------------
    def _input(self, call: str, *args: Any) -> None:
        for tap in self.taps:
            try:
                tap.on_input(call, args)
            except Exception as e:
                self._tap_failed(tap, e)

    def _tap_failed(self, tap: Any, e: Exception) -> None:
        if tap in self.taps:
            self.taps.remove(tap)
        self.log_event({"t": round(self.now_s, 6), "event": "tap_failed", "level": "error", "tap": type(tap).__name__,
                   "error": f"{type(e).__name__}: {e}", "why": "it hears no more of this session"})

    def submit(self, goals: list[Goal]) -> None:
        self._input("submit", goals)
        self.goals_submitted += len(goals)
        self.controller.submit(goals)

    def request_stop(self) -> None:
        self._input("request_stop")
        self.controller.request_stop()

    def request_clear_faults(self) -> None:
        self._input("request_clear_faults")
        self.controller.request_clear_faults()

    def request_estop(self) -> None:
        self._input("request_estop")
        self.controller.request_estop()

    def cut_off(self, why: str) -> bool:
        """End the session here, between ticks, without a stop (a lockstep run's time limit): a
        joint whose tendon had begun to let go is uncertain (it may have turned unseen), the goal in
        progress is recorded aborted and the queued ones dropped, and the robot is held where it is
        (FAULT, ``why`` its reason; journaled and logged now: no tick follows). A robot at rest
        (idle, nothing queued), stopped or held already is left as it is. True if it cut."""
        c = self.controller
        if c.state == "STOPPED" or c.top_state == "FAULT" or (c.state == "IDLE" and not c.busy):
            return False
        for mover in c.movers():
            if mover.released:
                c.robot.doubt(mover.move.chain, mover.group.joints,
                              f"the run was cut off during its move ({mover.phase.lower()} phase): it may have "
                              f"turned unseen; its angle is dead-reckoned up to the cut-off", self.now_s)
        self._input("fault", why, "aborted")
        c.fault(why, "aborted")
        self._write_journal()
        events = c.drain_events()
        if events:
            self._handle_events(events)
        return True

    def progress_line(self) -> str:
        """Where a lockstep run is, in one line: simulated time, ticks, goals, state."""
        c = self.controller
        ended = [f"{n} {what}" for n, what in ((c.goals_failed, "failed"), (c.goals_aborted, "aborted")) if n]
        return (f"t={self.now_s:.1f} s simulated, {c.stats['ticks']} ticks, goals {c.goals_done}/"
                f"{self.goals_submitted} done{' (' + ', '.join(ended) + ')' if ended else ''}, state {c.state}")

    def _ack_journal(self) -> None:
        """The journal writer's word, given to the controller when it changed."""
        j = self.journal
        assert j is not None
        ack = (j.durable_seq, j.errors[-1] if j.errors else None)
        if ack != self._acked:
            self._acked = ack
            self._input("ack_journal", *ack)
            self.controller.ack_journal(*ack)

    def tick(self, now_s: float) -> list[Frame]:
        self.now_s = now_s
        if self.fault_bus is not None:
            self.fault_bus.pump()  # release delayed frames that fell due, even on a quiet tick
        if self.sim is not None and self.sim_port is not None:
            sim_now = now_s + self.opts.sim_clock_offset_s
            self.sim.receive(self.sim_port.recv_all(), sim_now)
            self.sim_port.send(self.sim.step(sim_now))
        frames_in = self.host_port.recv_all()
        if self.journal is not None:
            self._ack_journal()
        frames_out = self.controller.step(now_s, frames_in)
        self.host_port.send(frames_out)
        for tap in self.taps:
            try:
                tap.on_tick(now_s, frames_in, frames_out)
            except Exception as e:  # a recording that fails must not cost the journal its record
                self._tap_failed(tap, e)
        self._write_journal()
        events = self.controller.drain_events()
        if events:
            self._handle_events(events)
        for hook in self.hooks:
            hook(self, now_s, frames_out)
        return frames_out

    def _handle_events(self, events: list[dict[str, Any]]) -> None:
        for e in events:
            self.log_event(e)

    def _write_journal(self) -> None:
        records = self.controller.drain_journal()
        if self.journal is None or not records:
            return
        for seq, body in records:
            self.journal.put(seq, body)
        if self.synchronous_journal:
            self.journal.flush()
            self._ack_journal()

    def log_event(self, e: dict[str, Any]) -> None:
        if self.log is not None:
            self.log.emit(e)

    def close(self) -> None:
        self.host_port.close()
        if self.sim_port is not None:
            self.sim_port.close()
        if self.journal is not None:
            self.journal.close()

    # -- results -----------------------------------------------------------------------------
    def state_fields(self) -> dict[str, Any]:
        """The live part of the result — state, fault, estimate and its doubts, tensions, tip — in
        the result's shapes (one chain: plain lists). ``summary`` and the API's status use it."""
        c = self.controller
        est = c.q_deg()
        uncertain, reasons = c.estimate.uncertain_report()
        key = tuple(tuple(q) for q in est.values())
        if getattr(self, "_tips_of", None) != key:  # forward kinematics only when the estimate moved
            tips = {}
            for chain in self.cfg.chains:
                _, p = c.robot.geometry(chain).robot_fk(np.radians(est[chain.name]))  # in the robot frame
                tips[chain.name] = [round(float(x), 4) for x in p]
            self._tips_of, self._tips = key, tips
        tips = dict(self._tips)
        out: dict[str, Any] = {
            "robot": self.cfg.name,
            "state": c.state,
            "fault": c.fault_reason,
            "goals_done": c.goals_done,
            "goals_failed": c.goals_failed,
            "goals_aborted": c.goals_aborted,
            "q_deg_estimated": est,
            "q_deg_true": self.sim.q_deg() if self.sim else None,
            "tip_mm": tips,
            "uncertain_joints": uncertain,
            "uncertain_reasons": reasons,
            "tension_n": self._tensions_by_chain(),
            "needed_uncertain": c.needed_uncertain(),
            "all_locked": c.all_locked(),
        }
        return self.one_chain(out, ("q_deg_estimated", "q_deg_true", "tip_mm", "uncertain_joints",
                                     "uncertain_reasons"))

    def one_chain(self, out: dict[str, Any], keys: tuple[str, ...]) -> dict[str, Any]:
        """One chain: these per-chain fields become plain values, as the CLI shapes promise."""
        if len(self.cfg.chains) == 1:
            name = self.cfg.chains[0].name
            out["chain"] = name
            for k in keys:
                if out.get(k) is not None:
                    out[k] = out[k][name]
        return out

    def summary(self) -> dict[str, Any]:
        c = self.controller
        out = self.state_fields()
        out.update({
            "joint_states": {ch: {str(j): h for j, h in js.items()} for ch, js in c.joint_history().items()},
            "robot_states": list(c.machine.history),
            "goals": list(c.goal_records),
            "dropped": c.records_dropped(),  # the oldest goal records and states past the windows
            "nodes_not_disabled": list(c.nodes_not_disabled),
            "ticks": c.stats["ticks"],
            "stats": dict(c.stats),
            "bus": {"tx_frames": self.host_port.tx_frames, "tx_failures": self.host_port.tx_failures,
                    "tx_dropped": self.host_port.tx_dropped, "rx_frames": self.host_port.rx_frames},
            "notes": list(self.notes),
            "nodes": {str(m.node_id): {"name": m.name, "state": m.state.name, "status_counter_gaps": m.counter_gaps}
                      for m in c.nodes.values()},
        })
        if self.sim is not None:
            out["sim"] = {
                "slips": [{"t": t, "chain": name, "joint": j, "teeth": k}
                          for name, ch in self.sim.chains.items() for (t, j, k) in ch.slip_events],
                "ambiguous_shaft_moves": sum(len(ch.ambiguous_events) for ch in self.sim.chains.values()),
                "bad_frames": self.sim.bad_frames,
            }
        if self.fault_bus is not None:
            out["injected"] = dict(self.fault_bus.stats)
        return self.one_chain(out, ("joint_states",))

    def _tensions_by_chain(self) -> dict[str, Any]:
        """Last measured tension per group: keyed by group, or by chain then group when several."""
        t = self.controller.tension_report()
        if len(self.cfg.chains) == 1:
            return t
        return {c.name: {g.name: t[g.name] for g in c.groups} for c in self.cfg.chains}


class Progress:
    """A progress line every ``every_s`` of wall time (default ``PROGRESS_EVERY_S``) through
    ``say``, for a long lockstep run. The shell reads the wall clock between ticks, every
    ``CHECK_EVERY`` ticks; the controller never does, so its frames are the same with or without."""

    CHECK_EVERY = 64

    def __init__(self, say: Callable[[str], None], every_s: float | None = None,
                 clock: Callable[[], float] = time.monotonic):
        self.say = say
        self.every_s = PROGRESS_EVERY_S if every_s is None else every_s
        self.clock = clock
        self.start_s = clock()
        self.next_s = self.start_s + self.every_s
        self.lines = 0

    def tick(self, k: int, line: Callable[[], str]) -> None:
        """After tick ``k``: say ``line()`` if a line is due."""
        if k % self.CHECK_EVERY:
            return
        now = self.clock()
        if now < self.next_s:
            return
        self.say(f"{line()}, {now - self.start_s:.0f} s wall")
        self.next_s = now + self.every_s
        self.lines += 1


def run_lockstep(session: Session, max_sim_s: float = MAX_SIM_S, signals: Any = None,
                 progress: Progress | None = None, prefix: str = "") -> dict[str, Any]:
    """Run until the goals are done (then stop cleanly), a fault, or max_sim_s of virtual time
    (then the run is cut off: ``Session.cut_off``). ``signals`` (``stops``/``clears`` counters,
    e.g. plcd's) are acted on between ticks; ``progress`` says where the run is now and then
    (``prefix`` before each line)."""
    c = session.controller
    session.synchronous_journal = True
    period = session.cfg.period_s
    min_s = session.opts.scenario.duration_s if session.opts.scenario is not None else 0.0
    k = 0
    fault_tick: int | None = None
    seen_stops = seen_clears = 0
    while True:
        now_s = k * period
        if signals is not None and (signals.stops, signals.clears) != (seen_stops, seen_clears):
            if signals.stops > seen_stops:
                session.request_stop()
                if c.top_state == "FAULT":
                    break  # nothing to finish: a held robot stops where it is
            if signals.clears > seen_clears:
                session.request_clear_faults()
            seen_stops, seen_clears = signals.stops, signals.clears
        session.tick(now_s)
        k += 1
        if progress is not None:
            progress.tick(k, lambda: prefix + session.progress_line())
        if c.state == "STOPPED":
            break
        if c.state == "FAULT":
            # keep holding a moment so the hold setpoints reach the nodes, then give up
            if fault_tick is None:
                fault_tick = k
            elif k - fault_tick > 5:
                break
        elif c.state == "IDLE" and not c.busy and now_s >= min_s and not c.stop_requested:
            session.request_stop()
        if now_s >= max_sim_s:
            session.log_event({"t": now_s, "event": "sim_time_limit", "level": "error", "max_sim_s": max_sim_s})
            session.cut_off(f"time limit reached: --max-sim-s {max_sim_s:g} s of simulated time: the run was cut off")
            break
    out = session.summary()
    out["sim_s"] = round(k * period, 6)
    return out
