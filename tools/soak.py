"""Soak: a million ticks in lockstep on each shipped robot, everything at random. Prints JSON.

Each robot runs in a lockstep ``Session`` (the simulator behind a virtual bus) with the safety
invariants checked on every tick (``plc_ctrl.sim.invariants.InvariantChecker``: a joint not
listed as uncertain equals the simulator's angle, the shaft turns only with one single-joint
group free, no tension beyond the maximum, locked estimates on a tooth). Meanwhile, seeded:

- **goals** whenever the robot is idle: a batch of one to three steps — on-tooth targets
  (``reconfigure``, ``move_joint``, ``rotate_joint``), stiffness changes (a preset, a number
  within every group's limits, ``slack``, ``auto``), waits — some declaring a load (a force at a
  unit) or ``load: none``. Each batch is dry-run first from where the robot is (its estimate,
  programmed tensions and declared load), as plcd checks a task file; what the dry run refuses
  is counted and another is drawn. The simulator carries the load the controller was told of
  (an ``ExternalLoad``) from the moment the goal that declares it starts — a stiffness step's
  from the moment it is done (``LoadMirror``).
- **an operator who looked**: joints that became uncertain get a ``set_estimate`` from the
  simulator's truth now and then, so absolute moves keep running.
- **bus fault episodes** (``plc_ctrl.sim.faultbus``): drops, delays, duplicates and reorders — on
  every frame at a low rate, on one node's frames, on one message — from a few ticks to most of a
  second. The first episode is an outage of one node, so even a short soak faults once.
- **after a fault**, once the episode is over, a clear (``Controller.request_clear_faults``), and on.

At the end no new goals or faults come; the robot is brought to idle and every joint it does not
list as uncertain must equal the simulator's. Memory: the resident set size (/proc/self/statm)
at the start, after the first tenth of the ticks (warm) and at the end.

    python tools/soak.py [--ticks 1000000] [--config five_unit_arm.yaml ...] [--seed 1] [--progress | --no-progress]

``--progress``: a line on stderr every ~5 s of wall time (simulated time, ticks, goals, state); on
by itself when stderr is a terminal, so the JSON on stdout (and a redirected stderr) stay clean.

prints ``{"seed", "ticks", "robots": {config: {...}}}`` and exits 1 if a run failed: an invariant
broke, an "internal error" fault, the robot was not back to idle a minute after a fault (a
recovery loop: goals stop), or a known joint differed from the simulator's at the end.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import sys
import time
import zlib
from collections import Counter, deque
from pathlib import Path
from typing import Any, Callable

import can
import numpy as np

import firmware_protocol as fp
from plc_ctrl.config import ChainConfig, RobotConfig, load_config
from plc_ctrl.control.controller import Controller
from plc_ctrl.control.goals import (
    AUTO,
    KEEP_LOAD,
    SLACK,
    DeclaredLoad,
    Goal,
    MoveJoint,
    Reconfigure,
    RotateJoint,
    SetEstimate,
    SetStiffness,
    Wait,
    goal_kind,
)
from plc_ctrl.control.planner import PlanError
from plc_ctrl.control.recent import Recent
from plc_ctrl.sim.faultbus import Delay, Drop, Duplicate, Fault, FaultBus, Reorder, by_message, by_node
from plc_ctrl.shell.session import Progress, Session, SessionOptions
from plc_ctrl.sim import SimRobot
from plc_ctrl.sim.invariants import InvariantChecker
from plc_ctrl.sim.loads import ExternalLoad
from plc_ctrl.control.dryrun import DryRun

ROOT = Path(__file__).resolve().parents[1]
CONFIG_DIR = ROOT / "config"
SHIPPED = sorted(p.name for p in CONFIG_DIR.glob("*.yaml"))

MAX_LOAD_N = 12.0  # drawn magnitude of a declared load; the dry run refuses what a chain cannot hold
EPISODE_GAP_S = 5.0  # mean time between bus fault episodes
FIRST_EPISODE_S = 1.0
HOLD_AFTER_FAULT_S = 0.2  # the robot held at its fault this long before the clear
CLEAR_RETRY_S = 2.0  # a clear that did not bring the robot back is asked again after this
FINISH_S = 60.0  # at the end: at most this long to reach idle
NO_RECOVERY_S = 60.0  # a robot not back to idle this long after a fault, clears and all: a failure
BATCH_ATTEMPTS = 12  # draws per batch before falling back to a recovery batch


def rss_kb() -> int:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * (os.sysconf("SC_PAGE_SIZE") // 1024)


def gist(text: str, limit: int = 110) -> str:
    """A message with its numbers blanked, to count messages of one kind together."""
    return re.sub(r"\d+(\.\d+)?(e[-+]?\d+)?", "#", text)[:limit]


# ---------------------------------------------------------------------------------------------
# the bus: straight through, or through a FaultBus for the length of an episode


class EpisodeBus(can.BusABC):
    """The host's bus. Between episodes frames pass untouched; during one, a ``FaultBus`` with the
    episode's faults (windowed on the session clock) sits in between. When the episode is over,
    what it held back is let go and read out before anything newer."""

    def __init__(self, inner: can.BusABC, clock: Callable[[], float]):
        self.inner = inner
        self.clock = clock
        self.faulty: FaultBus | None = None
        self.end_s = -math.inf
        self.pending: deque[can.Message] = deque()
        self.injected: Counter[str] = Counter()
        super().__init__(channel="soak")

    @property
    def active(self) -> bool:
        return self.faulty is not None

    def begin(self, faults: list[Fault], seed: int, end_s: float) -> None:
        self.end()
        self.faulty = FaultBus(self.inner, faults, seed=seed, clock=self.clock, shutdown_inner=False)
        self.end_s = end_s

    def end(self) -> None:
        fb, self.faulty = self.faulty, None
        if fb is None:
            return
        fb.flush()
        m = fb.recv(0.0)  # its windows are over: frames now pass it untouched
        while m is not None:
            self.pending.append(m)
            m = fb.recv(0.0)
        self.injected.update(fb.stats)
        fb.shutdown()

    def pump(self) -> None:
        """Once per tick: end an episode that is over, release delayed frames that fell due."""
        if self.faulty is not None and self.clock() >= self.end_s:
            self.end()
        if self.faulty is not None:
            self.faulty.pump()

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        (self.faulty or self.inner).send(msg, timeout)

    def recv(self, timeout: float | None = None) -> can.Message | None:
        if self.pending:
            return self.pending.popleft()
        return (self.faulty or self.inner).recv(timeout)

    def shutdown(self) -> None:
        self.end()
        super().shutdown()
        self.inner.shutdown()


def draw_episode(rng: np.random.Generator, cfg: RobotConfig, now_s: float, first: bool) -> tuple[str, list[Fault], float]:
    """(kind, faults, duration) of one episode starting at ``now_s``."""
    kind = "outage" if first else str(rng.choice(["noise", "outage", "lag", "storm"], p=[0.4, 0.2, 0.2, 0.2]))
    node = int(rng.choice(cfg.node_ids))
    message = str(rng.choice([m for m in fp.message_names() if not fp.is_broadcast(m)]))
    direction = str(rng.choice(["tx", "rx", "both"]))
    if first:  # the host hears nothing of one node for longer than its telemetry timeout: a fault
        duration = float(rng.uniform(2.0, 4.0)) * cfg.safety.telemetry_timeout_s + 0.05
        faults: list[Fault] = [Drop(match=by_node(node), direction="rx")]
    elif kind == "outage":  # one node unheard (rx), unreachable (tx) or both: a timeout, a watchdog
        duration = float(rng.uniform(0.1, 0.6))
        faults = [Drop(match=by_node(node), rate=float(rng.uniform(0.7, 1.0)), direction=direction)]
    elif kind == "lag":
        duration = float(rng.uniform(0.05, 0.5))
        match = by_node(node) if rng.random() < 0.5 else None
        faults = [Delay(seconds=float(rng.uniform(0.004, 0.08)), match=match, rate=float(rng.uniform(0.2, 1.0)),
                        direction=direction)]
    elif kind == "storm":
        duration = float(rng.uniform(0.05, 0.5))
        match = by_message(message) if rng.random() < 0.5 else None
        faults = [Duplicate(copies=int(rng.integers(1, 4)), match=match, rate=float(rng.uniform(0.2, 1.0)),
                            direction=direction),
                  Reorder(after=int(rng.integers(1, 6)), match=match, rate=float(rng.uniform(0.2, 1.0)),
                          direction=direction)]
    else:  # noise: a little of everything, everywhere
        duration = float(rng.uniform(0.2, 1.0))
        faults = []
        for cls in (Drop, Delay, Duplicate, Reorder):
            if rng.random() < 0.6:
                extra: dict[str, Any] = {"steps": int(rng.integers(1, 6))} if cls is Delay else {}
                faults.append(cls(rate=float(rng.uniform(0.005, 0.1)), direction=str(rng.choice(["tx", "rx", "both"])),
                                  **extra))
        faults = faults or [Drop(rate=0.05)]
    window = {"start_s": now_s, "end_s": now_s + duration}
    return kind, [type(f)(**{**f.__dict__, **window}) for f in faults], duration


# ---------------------------------------------------------------------------------------------
# the load the controller was told of, on the simulated robot


class LoadMirror:
    """A tick hook: each chain of the simulator carries the load the controller declares for it,
    put on as an operator would. A load declared on a move or a wait is there from the moment
    that goal starts (the robot checks it in every configuration the goal passes, the first
    included). A ``stiffness`` step's load is the one the new tension is for (it is checked with
    the tensions after the change, ``auto`` sizes them for it): the old load comes off as the
    step starts and the new one goes on once the step is done — not while a group is still at a
    tension that was never meant to hold it (a tip load on the pipe robot's rear, still locked
    at 42 N on its way to slack, tips all thirteen rings and latches OVER_TENSION). A step that
    does not get done leaves its load off: the robot was never set for it."""

    def __init__(self) -> None:
        self.last: dict[str, DeclaredLoad] = {}
        self.pending: dict[str, tuple[DeclaredLoad, int]] = {}  # chain → (load, index of its goal's record)
        self.deferred = 0

    def __call__(self, session: Session, now_s: float, frames_out) -> None:
        c = session.controller
        if self.pending:
            self._settle(session, c.goal_records)
        declared = c.robot.declared_load
        if declared == self.last:
            return
        stiffening = c.state.startswith("EXECUTING_STIFFNESS")
        for name in session.sim.chains:
            ld = declared.get(name)
            if ld == self.last.get(name):
                continue
            self.pending.pop(name, None)
            if ld is not None and stiffening:  # on when the step that declared it is done
                self.pending[name] = (ld, c.goal_records.total)
                self.deferred += 1
                ld = None
            self._put(session, name, ld)
        self.last = dict(declared)

    def _settle(self, session: Session, records: Recent[dict]) -> None:
        for name, (ld, index) in list(self.pending.items()):
            if records.total > index:
                del self.pending[name]
                ended, _ = records.since(index)
                if ended and ended[0]["outcome"] == "done":  # (none: the window overran it; left off)
                    self._put(session, name, ld)

    @staticmethod
    def _put(session: Session, name: str, ld: DeclaredLoad | None) -> None:
        session.sim.chains[name].loads = ([] if ld is None else
                                          [ExternalLoad(name, ld.force_n, unit=ld.unit, offset_mm=ld.offset_mm)])


class EventCounter:
    """Stands in for the event log: counts events, keeps the gist of fault reasons."""

    def __init__(self) -> None:
        self.counts: Counter[str] = Counter()
        self.fault_reasons: Counter[str] = Counter()
        self.joints_made_uncertain = 0
        self.internal_errors: list[str] = []
        self.last_fault_reason = ""
        self.faults_during: Counter[str] = Counter()  # by the bus episode on when the fault struck
        self.context: Callable[[], str] = lambda: "none"

    def emit(self, e: dict[str, Any]) -> None:
        name = e.get("event", "?")
        self.counts[name] += 1
        if name == "fault":
            reason = str(e.get("reason"))
            self.last_fault_reason = reason
            self.fault_reasons[gist(reason)] += 1
            self.faults_during[self.context()] += 1
            if reason.startswith("internal error"):
                self.internal_errors.append(f"t={e.get('t')}: {reason}"[:300])
        elif name == "joint_uncertain":
            self.joints_made_uncertain += len(e.get("joints", ()))


# ---------------------------------------------------------------------------------------------
# goals


def dry_run_from(c: Controller) -> DryRun:
    """The task dry run, started where the robot is: its estimate, programmed tensions, load."""
    dry = DryRun(c.cfg, c.estimate)
    dry.tension = dict(c.robot.programmed_tensions_or_slack())
    dry.load = dict(c.robot.declared_load)
    return dry


def movable_joints(chain: ChainConfig) -> list[int]:
    """Joints that can turn on their own (a joint of a multi-joint group frees with the others)."""
    return [j for j in range(1, chain.n_joints + 1) if not chain.group_of_joint(j).is_multi_joint]


class GoalMaker:
    """Random batches of goals the dry run accepts, from where the robot is."""

    KINDS = ["move_joint", "reconfigure", "rotate_joint", "stiffness", "wait"]
    WEIGHTS = [0.3, 0.2, 0.2, 0.2, 0.1]

    def __init__(self, cfg: RobotConfig, rng: np.random.Generator):
        self.cfg = cfg
        self.rng = rng
        self.presets = dict(cfg.stiffness_presets_n)
        self.batches = 0
        self.submitted: Counter[str] = Counter()
        self.dry_run_refused: Counter[str] = Counter()
        self.recovery_batches = 0
        self.looks = 0
        self.joints_told = 0
        self.loads_declared = 0
        self.loads_removed = 0

    # -- one batch ---------------------------------------------------------------------------
    def batch(self, c: Controller, sim: SimRobot) -> list[Goal]:
        self.batches += 1
        for _ in range(BATCH_ATTEMPTS):
            goals = self._draw(c, sim)
            why = self._refusal(c, goals)
            if why is None:
                return self._count(goals)
            self.dry_run_refused[gist(why.split(": ", 1)[-1], 80)] += 1
        self.recovery_batches += 1
        goals = self._recovery(c, sim)
        return self._count(goals if self._refusal(c, goals) is None else [Wait(0.5, f"soak[{self.batches}]")])

    def _count(self, goals: list[Goal]) -> list[Goal]:
        for g in goals:
            self.submitted[goal_kind(g)] += 1
            if isinstance(g, SetEstimate):
                self.looks += 1
                self.joints_told += sum(q is not None for q in g.q_rad)
            if isinstance(g.load, DeclaredLoad):
                self.loads_declared += 1
            elif g.load is None:
                self.loads_removed += 1
        return goals

    def _refusal(self, c: Controller, goals: list[Goal]) -> str | None:
        dry = dry_run_from(c)
        try:
            for g in goals:
                dry.step(g)
        except PlanError as e:
            return str(e)
        return None

    def _draw(self, c: Controller, sim: SimRobot) -> list[Goal]:
        rng = self.rng
        chain = self.cfg.chains[int(rng.integers(len(self.cfg.chains)))]
        goals: list[Goal] = []
        if c.estimate.uncertain_joints(chain.name) and rng.random() < 0.5:
            look = self._look(c, sim, chain)
            if look is not None:
                goals.append(look)
        weak = [g.name for g in chain.groups if self._weak(c, g)]
        if weak and rng.random() < 0.5:
            goals.append(self._firm_up(chain, weak))
        for _ in range(int(rng.integers(1, 3))):
            kind = str(rng.choice(self.KINDS, p=self.WEIGHTS))
            goals.append(getattr(self, f"_{kind}")(c, chain))
        return [self._with_load(c, chain, g, i) for i, g in enumerate(goals)]

    def _where(self, i: int) -> str:
        return f"soak[{self.batches}].steps[{i}]"

    # -- steps -------------------------------------------------------------------------------
    def _move_joint(self, c: Controller, chain: ChainConfig) -> Goal:
        j = int(self.rng.choice(movable_joints(chain)))
        return MoveJoint(chain.name, j, int(self.rng.integers(chain.teeth)) * chain.tooth_rad)

    def _reconfigure(self, c: Controller, chain: ChainConfig) -> Goal:
        teeth = c.estimate.teeth(chain.name)
        movable = movable_joints(chain)
        for j in self.rng.choice(movable, size=int(self.rng.integers(1, min(3, len(movable)) + 1)), replace=False):
            teeth[int(j) - 1] = int(self.rng.integers(chain.teeth))
        return Reconfigure(chain.name, tuple(t * chain.tooth_rad for t in teeth))

    def _rotate_joint(self, c: Controller, chain: ChainConfig) -> Goal:
        j = int(self.rng.choice(movable_joints(chain)))
        k = int(self.rng.choice([-3, -2, -1, 1, 2, 3]))
        return RotateJoint(chain.name, j, k * chain.tooth_rad)

    def _stiffness(self, c: Controller, chain: ChainConfig) -> Goal:
        rng = self.rng
        groups = [g for g in chain.groups if rng.random() < 0.5] or [chain.groups[int(rng.integers(len(chain.groups)))]]
        names = tuple(g.name for g in groups)
        u = rng.random()
        if u < 0.08:
            return SetStiffness(chain.name, names, SLACK)
        if u < 0.18:
            return SetStiffness(chain.name, names, AUTO)
        if u < 0.6:
            preset = str(rng.choice(list(self.presets)))
            return SetStiffness(chain.name, names, self.presets[preset], preset=preset)
        lo = max(g.engage_tension_n for g in groups)
        hi = min(g.max_tension_n for g in groups)
        return SetStiffness(chain.name, names, round(float(rng.uniform(lo, hi)), 1))

    def _wait(self, c: Controller, chain: ChainConfig) -> Goal:
        return Wait(round(float(self.rng.uniform(0.05, 1.0)), 3))

    def _firm_up(self, chain: ChainConfig, names: list[str]) -> Goal:
        """Soft or slack groups locked again, at a tension that lets the chain's joints move."""
        tension = max(self.cfg.group(n).lock_tension_min_n for n in names) + 5.0
        return SetStiffness(chain.name, tuple(names), tension)

    def _with_load(self, c: Controller, chain: ChainConfig, g: Goal, i: int) -> Goal:
        """The goal with its ``where``, and now and then a load declared on the chain (or taken away)."""
        rng = self.rng
        load: Any = KEEP_LOAD
        u = rng.random()
        if u < 0.12:
            direction = rng.normal(size=3)
            force = direction / np.linalg.norm(direction) * rng.uniform(0.5, MAX_LOAD_N)
            load = DeclaredLoad(chain.name, tuple(round(float(x), 2) for x in force),
                                int(rng.integers(0, chain.n_joints + 1)))
        elif u < 0.2 and c.robot.declared_load:
            load = None  # (on a wait, which names no chain: every chain's load goes)
        return type(g)(**{**g.__dict__, "where": self._where(i), "load": load})

    # -- recovery ----------------------------------------------------------------------------
    def _weak(self, c: Controller, g) -> bool:
        t = c.robot.programmed_tensions_or_slack()[g.name]
        return t == SLACK or t < g.lock_tension_min_n

    def _look(self, c: Controller, sim: SimRobot, chain: ChainConfig) -> SetEstimate | None:
        """Someone looked at the robot: the uncertain joints that are locked on a tooth, as they are."""
        truth = sim.chains[chain.name]
        q: list[float | None] = [None] * chain.n_joints
        for j in c.estimate.uncertain_joints(chain.name):
            if self._weak(c, chain.group_of_joint(j)) or not truth.engaged[j - 1]:
                continue
            k = truth.q_rad[j - 1] / chain.tooth_rad
            if abs(k - round(k)) < 1e-6:
                q[j - 1] = (int(round(k)) % chain.teeth) * chain.tooth_rad
        if all(x is None for x in q):
            return None
        return SetEstimate(chain.name, tuple(q))

    def _recovery(self, c: Controller, sim: SimRobot) -> list[Goal]:
        """Nothing drawn passed: the load taken away, every group locked again, then a look."""
        chain = self.cfg.chains[int(self.rng.integers(len(self.cfg.chains)))]
        goals: list[Goal] = [SetStiffness(chain.name, (g.name,), g.locked_tension_n, self._where(i),
                                          load=None if i == 0 else KEEP_LOAD)
                             for i, g in enumerate(chain.groups)]
        look = self._look(c, sim, chain)
        return goals + ([look] if look is not None else [])


# ---------------------------------------------------------------------------------------------
# one robot's soak


class Soak:
    def __init__(self, cfg: RobotConfig, seed: int):
        self.cfg = cfg
        self.rng = np.random.default_rng([seed, zlib.crc32(cfg.name.encode())])
        self.now_s = 0.0
        self.events = EventCounter()
        self.bus: EpisodeBus | None = None

        def wrap(inner: can.BusABC) -> EpisodeBus:
            self.bus = EpisodeBus(inner, lambda: self.now_s)
            return self.bus

        self.session = Session(cfg, SessionOptions(wrap_host_bus=wrap, log=self.events))
        self.session.synchronous_journal = True
        self.checker = InvariantChecker(cfg)
        self.loads = LoadMirror()
        self.session.hooks += [self.checker, self.loads]
        self.c = self.session.controller
        self.goals = GoalMaker(cfg, self.rng)
        self.outcomes: Counter[str] = Counter()
        self.by_kind: dict[str, Counter[str]] = {}
        self.errors: dict[str, Counter[str]] = {"refused": Counter(), "failed": Counter()}
        self.episodes: Counter[str] = Counter()
        self.episode_kind: str | None = None
        self.events.context = lambda: self.episode_kind if self.bus.active else "none"
        self.next_episode_s = FIRST_EPISODE_S
        self.fault_since: float | None = None
        self.last_clear_s = -math.inf
        self.longest_recovery_s = 0.0
        self.idle_since: float | None = None
        self.idle_pause_s = 0.0
        self.k = 0
        self._seen_records = 0

    # -- the loop ------------------------------------------------------------------------------
    def tick(self, faults: bool = True, goals: bool = True) -> None:
        self.now_s = self.k * self.cfg.period_s
        if faults and self.now_s >= self.next_episode_s and not self.bus.active:
            self._begin_episode()
        self.bus.pump()
        self.session.tick(self.now_s)
        self.k += 1
        self._read_outcomes()
        if self.events.internal_errors:
            raise SoakFailure(f"internal error: {self.events.internal_errors[0]}")
        self._supervise(goals)

    def _begin_episode(self) -> None:
        first = not self.episodes
        kind, faults, duration = draw_episode(self.rng, self.cfg, self.now_s, first)
        self.episodes[kind] += 1
        self.episode_kind = kind
        self.bus.begin(faults, int(self.rng.integers(2**31)), self.now_s + duration)
        self.next_episode_s = self.now_s + duration + 0.5 + float(self.rng.exponential(EPISODE_GAP_S))

    def _supervise(self, goals: bool) -> None:
        c = self.c
        if c.top_state == "FAULT":
            if self.fault_since is None:
                self.fault_since = self.now_s
            if self.now_s - self.fault_since > NO_RECOVERY_S:  # a recovery loop: goals have stopped
                raise SoakFailure(f"not back to idle {NO_RECOVERY_S:g} s after a fault ({self.events.counts['clear_faults']} "
                                  f"clears so far); the last fault: {self.events.last_fault_reason}")
            held = self.now_s - self.fault_since >= HOLD_AFTER_FAULT_S
            if held and not self.bus.active and self.now_s - self.last_clear_s >= CLEAR_RETRY_S:
                c.request_clear_faults()
                self.last_clear_s = self.now_s
            return
        idle = c.state == "IDLE" and not c.busy
        if idle and self.fault_since is not None:
            self.longest_recovery_s = max(self.longest_recovery_s, self.now_s - self.fault_since)
            self.fault_since = None
        if not idle:
            self.idle_since = None
            return
        if self.idle_since is None:
            self.idle_since = self.now_s
            self.idle_pause_s = float(self.rng.uniform(0.0, 0.2))
        if goals and self.now_s - self.idle_since >= self.idle_pause_s:
            self.session.submit(self.goals.batch(c, self.session.sim))

    def _read_outcomes(self) -> None:
        records, unread = self.c.goal_records.since(self._seen_records)
        if unread:  # read every tick: none, unless one tick ends more goals than the window holds
            self.outcomes["unread"] += unread
        for r in records:
            outcome = r["outcome"]
            self.outcomes[outcome] += 1
            self.by_kind.setdefault(r["kind"], Counter())[outcome] += 1
            if outcome in self.errors and r.get("error"):
                self.errors[outcome][gist(str(r["error"]))] += 1
        self._seen_records = self.c.goal_records.total

    # -- the end -------------------------------------------------------------------------------
    def finish(self) -> None:
        """No new goals or faults: run to idle (clearing a fault), let lifted rings show, stop."""
        self.bus.end()
        end_s = self.now_s + FINISH_S
        while self.now_s < end_s and not (self.c.state == "IDLE" and not self.c.busy):
            self.tick(faults=False, goals=False)
        end_s = self.now_s + 0.5
        while self.now_s < end_s and self._known_ring_lifted():
            self.tick(faults=False, goals=False)

    def _known_ring_lifted(self) -> bool:
        return any(ch.load_state.lifted[j - 1] and self.c.estimate.known(name, j)
                   for name, ch in self.session.sim.chains.items() for j in range(1, ch.cfg.n_joints + 1))

    def known_joints_wrong(self) -> tuple[int, list[str]]:
        """(known joints compared, those that differ from the simulator's angle)."""
        checked, wrong = 0, []
        for name, ch in self.session.sim.chains.items():
            for j in range(1, ch.cfg.n_joints + 1):
                if not self.c.estimate.known(name, j):
                    continue
                checked += 1
                est, true = self.c.q_rad[name][j - 1], float(ch.q_rad[j - 1])
                if abs((est - true + math.pi) % (2 * math.pi) - math.pi) > 1e-6:
                    wrong.append(f"{name} joint {j}: known at {math.degrees(est) % 360:.3f}°, "
                                 f"robot at {math.degrees(true) % 360:.3f}°")
        return checked, wrong

    def stop(self) -> None:
        self.c.request_stop()
        end_s = self.now_s + 10.0
        while self.now_s < end_s and self.c.state not in ("STOPPED", "FAULT"):
            self.tick(faults=False, goals=False)


class SoakFailure(Exception):
    pass


def kept_lengths(s: Soak) -> dict[str, int]:
    """Lengths of what the controller and simulator keep (what can grow): the controller's records
    are windows, with what they dropped beside them; the simulator's event lists are whole."""
    c, sim = s.c, s.session.sim
    dropped = c.records_dropped()
    return {"goal_records": len(c.goal_records), "goal_records_dropped": dropped["goals"],
            "robot_history": len(c.machine.history), "robot_history_dropped": dropped["robot_states"],
            "joint_history": sum(len(m.history) for m in c.joints.values()),
            "joint_history_dropped": dropped["joint_states"],
            **{f"sim_{k}": sum(len(getattr(ch, k)) for ch in sim.chains.values())
               for k in ("slip_events", "perch_events", "ambiguous_events")}}


def say(line: str) -> None:
    sys.stderr.write(line + "\n")
    sys.stderr.flush()


def soak(config: str | Path, ticks: int, seed: int, progress: bool | Progress = False, hooks=()) -> dict[str, Any]:
    """One robot's soak; its report. ``hooks``: more tick hooks (tests: a world changed unseen).
    ``progress``: a line on stderr every few seconds of wall time (or through this ``Progress``)."""
    cfg = load_config(config if Path(config).exists() else CONFIG_DIR / config)
    rss_start = rss_kb()
    wall0 = time.perf_counter()
    s = Soak(cfg, seed)
    s.session.hooks.extend(hooks)
    shown = progress if isinstance(progress, Progress) else Progress(say) if progress else None

    def line() -> str:
        return f"soak {cfg.name} ({100 * s.k / ticks:.0f}% of {ticks} ticks): {s.session.progress_line()}"

    failure = None
    rss_warm = None
    try:
        while s.k < ticks:
            s.tick()
            if s.k == max(1, ticks // 10):
                rss_warm = rss_kb()
            if shown is not None:
                shown.tick(s.k, line)
        main_ticks = s.k
        s.finish()
    except (AssertionError, SoakFailure) as e:  # an invariant broke, or an internal error
        failure = f"t={s.now_s:.4f} (tick {s.k}): {str(e)[:600]}"
        main_ticks = s.k
    checked, wrong = s.known_joints_wrong()
    if wrong and failure is None:
        failure = f"known joints differ from the simulator's at the end: {'; '.join(wrong)[:600]}"
    uncertain, _ = s.c.estimate.uncertain_report()
    state_at_end = s.c.state
    if failure is None:
        try:
            s.stop()
        except (AssertionError, SoakFailure) as e:
            failure = f"while stopping, t={s.now_s:.4f}: {str(e)[:600]}"
    s.session.close()
    wall = time.perf_counter() - wall0
    chk, gm = s.checker, s.goals
    return {
        "config": Path(config).name,
        "seed": seed,
        "ticks": main_ticks,
        "finish_ticks": s.k - main_ticks,
        "sim_s": round(s.now_s, 3),
        "goals": {"batches": gm.batches, "submitted": sum(gm.submitted.values()), **dict(s.outcomes),
                  "by_kind": {k: dict(v) for k, v in sorted(s.by_kind.items())},
                  "dry_run_refused": sum(gm.dry_run_refused.values()), "recovery_batches": gm.recovery_batches},
        "dry_run_refusals": dict(gm.dry_run_refused.most_common(6)),
        "runtime_errors": {k: dict(v.most_common(6)) for k, v in s.errors.items()},
        "loads": {"declared": gm.loads_declared, "removed": gm.loads_removed,
                  "on_when_stiffness_done": s.loads.deferred},
        "faults": s.events.counts["fault"],
        "clears": s.events.counts["clear_faults"],
        "fault_reasons": dict(s.events.fault_reasons.most_common(10)),
        "longest_recovery_s": round(s.longest_recovery_s, 3),
        "faults_during": dict(s.events.faults_during),
        "bus": {"episodes": dict(s.episodes), "injected": dict(s.bus.injected)},
        "uncertain": {"joints_made_uncertain": s.events.joints_made_uncertain, "looks": gm.looks,
                      "joints_told": gm.joints_told, "at_end": uncertain},
        "known_joints_at_end": {"checked": checked, "wrong": wrong},
        "invariants": {"ticks": chk.ticks, "known_checks": chk.known_checks, "shaft_moves": chk.shaft_moves,
                       "tendon_setpoints": chk.tendon_setpoints,
                       "max_commanded_tension_n": round(chk.max_commanded_tension_n, 2)},
        "events": {k: s.events.counts[k] for k in ("overload", "ring_tipping", "teeth_may_have_skipped",
                                                    "goal_refused", "implausible_sample") if s.events.counts[k]},
        "state_at_end": state_at_end,
        "rss_kb": {"start": rss_start, "warm": rss_warm, "end": rss_kb()},
        "kept": kept_lengths(s),
        "wall_s": round(wall, 2),
        "ticks_per_s": round(s.k / wall) if wall > 0 else None,
        "failure": failure,
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description="A long lockstep soak of each shipped robot; prints JSON.")
    p.add_argument("--ticks", type=int, default=1_000_000, help="control ticks per robot (default 10^6)")
    p.add_argument("--config", action="append", help="a robot config (file or shipped name); default: every shipped one")
    p.add_argument("--seed", type=int, default=1, help="seed of everything random (default 1)")
    p.add_argument("--progress", action=argparse.BooleanOptionalAction, default=None,
                   help="a line on stderr every ~5 s of wall time (default: when stderr is a terminal)")
    args = p.parse_args(argv)
    if args.ticks < 1:
        print("soak: --ticks must be at least 1", file=sys.stderr)
        return 2
    if args.seed < 0:
        print("soak: --seed must be 0 or more", file=sys.stderr)
        return 2
    configs = args.config or SHIPPED
    missing = [c for c in configs if not Path(c).exists() and not (CONFIG_DIR / c).exists()]
    if missing:
        print(f"soak: --config: no such config {missing[0]!r} (shipped: {', '.join(SHIPPED)})", file=sys.stderr)
        return 2
    progress = sys.stderr.isatty() if args.progress is None else args.progress
    robots = {Path(c).name: soak(c, args.ticks, args.seed, progress) for c in configs}
    print(json.dumps({"seed": args.seed, "ticks": args.ticks, "robots": robots}, indent=2, allow_nan=False))
    return 1 if any(r["failure"] for r in robots.values()) else 0


if __name__ == "__main__":
    sys.exit(main())
