"""The estimate is never silently wrong: an acceptance matrix over the ways the world breaks it.

Loads that tip rings (idle and during moves), stuck actuators whose load cells lie, faults and
clears in every phase of a joint move, restarts from the journal in every phase against a robot
that kept its state (a fresh Session, and Controller, against the same SimRobot) — on every
shipped robot. In every run, on every tick, a locked joint that is not uncertain equals the
simulator's angle (the InvariantChecker), and at the end every joint that is not in
``uncertain_joints`` does.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable

import pytest

from plc_ctrl.config import RobotConfig, load_config
from plc_ctrl.control.goals import MoveJoint, Reconfigure, RotateJoint, Wait
from plc_ctrl.shell.session import Session, SessionOptions
from plc_ctrl.sim.faults import PlantFault
from plc_ctrl.sim.loads import ExternalLoad

from tests.conftest import InvariantChecker, config_path

pytestmark = pytest.mark.slow  # (make test-fast leaves these out)

PHASES = ["RELEASE", "ROTATE", "LOCK", "VERIFY"]


def deg(*q: float) -> tuple[float, ...]:
    return tuple(math.radians(x) for x in q)


@dataclass(frozen=True)
class Robot:
    config: str
    first: Any  # a goal whose first joint move the faults strike
    moved: tuple[str, int]  # (chain, joint) that move turns
    other: tuple[str, int]  # a joint of the same chain the follow-up moves while that one may be uncertain
    loads: tuple[ExternalLoad, ...]  # loads beyond the lever-model thresholds (tuned on the plant: see below)
    node: int  # a tendon node for the stuck-actuator runs


ROBOTS = {
    # the 7 N twist: lifts joints 1-3 clear and slips teeth; 6 N lifts 1-2, slips none
    "arm": Robot("five_unit_arm.yaml", Reconfigure("arm", deg(36, 72, 0, 288, 144)), ("arm", 1), ("arm", 5),
                 (ExternalLoad("arm", (0.0, -7.0, -7.0)), ExternalLoad("arm", (0.0, -6.0, -6.0))), 2),
    # 12.7 N twisting the right fingertip: lifts 1-2 and slips; 9.9 N on the left tips rings only
    "gripper": Robot("gripper.yaml", MoveJoint("right", 2, math.radians(72)), ("right", 2), ("right", 3),
                     (ExternalLoad("right", (0.0, -9.0, -9.0)), ExternalLoad("left", (0.0, -7.0, -7.0))), 5),
    # at the pipe robot's tip: 9.9 N lifts joint 14 clear; 10 N sideways tips the rear ring only
    "pipe": Robot("pipe_robot.yaml", MoveJoint("pipe", 15, math.radians(108)), ("pipe", 15), ("pipe", 16),
                  (ExternalLoad("pipe", (0.0, -7.0, -7.0), unit=16), ExternalLoad("pipe", (0.0, -10.0, 0.0), unit=16)), 3),
}


@dataclass
class Run:
    """A lockstep session driven tick by tick, with the invariants checked on every tick."""

    cfg: RobotConfig
    opts: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.session = Session(self.cfg, SessionOptions(**self.opts))
        self.session.synchronous_journal = True
        self.checker = InvariantChecker(self.cfg)
        self.session.hooks.append(self.checker)
        self.c = self.session.controller
        self.k = 0

    @property
    def now_s(self) -> float:
        return self.k * self.cfg.period_s

    def tick(self) -> None:
        self.session.tick(self.now_s)
        self.k += 1

    def until(self, cond: Callable[[], bool], max_s: float) -> bool:
        end = self.now_s + max_s
        while self.now_s < end:
            self.tick()
            if cond():
                return True
        return False

    def idle(self) -> bool:
        return self.c.top_state == "IDLE" and not self.c.busy

    def finish(self, max_s: float = 30.0) -> dict:
        """Run to the end: stop once idle; on a fault hold half a second (the loads go on), then
        give up. A ring a load lifts off its teeth is seen two status samples later: while a
        known joint's ring is lifted, wait (at most 0.1 s) for the host to say so."""
        end = self.now_s + max_s
        while self.now_s < end and self.c.state != "STOPPED":
            self.tick()
            if self.idle():
                self.c.request_stop()
            if self.c.top_state == "FAULT":
                self.until(lambda: False, 0.5)
                break
        self.until(lambda: not self.known_ring_lifted(), 0.1)
        r = self.session.summary()
        self.session.close()
        return r

    def known_ring_lifted(self) -> bool:
        return any(chain.load_state.lifted[j - 1] and self.c.estimate.known(name, j)
                   for name, chain in self.session.sim.chains.items() for j in range(1, chain.cfg.n_joints + 1))


def assert_known_joints_right(r: dict, cfg: RobotConfig) -> None:
    est, true, unc = r["q_deg_estimated"], r["q_deg_true"], r["uncertain_joints"]
    if len(cfg.chains) == 1:
        est, true, unc = {cfg.chains[0].name: est}, {cfg.chains[0].name: true}, {cfg.chains[0].name: unc}
    for chain in est:
        for j, (e, t) in enumerate(zip(est[chain], true[chain]), start=1):
            if j not in unc[chain]:
                assert abs((e - t + 180.0) % 360.0 - 180.0) < 1e-6, (
                    f"{chain} joint {j} is not listed uncertain, yet estimated {e}° with the robot at {t}° "
                    f"(uncertain: {r['uncertain_reasons']})")


def robot(name: str) -> tuple[Robot, RobotConfig]:
    rb = ROBOTS[name]
    return rb, load_config(config_path(rb.config))


def follow_up(rb: Robot) -> list:
    """What an operator runs next: turn the joint that may be uncertain (allowed), move another."""
    chain, j = rb.moved
    oc, oj = rb.other
    return [RotateJoint(chain, j, math.radians(36)), MoveJoint(oc, oj, math.radians(72))]


# -- loads ---------------------------------------------------------------------------------------

@pytest.mark.parametrize("name", sorted(ROBOTS))
@pytest.mark.parametrize("load_index", [0, 1])
@pytest.mark.parametrize("when", ["idle", "moving"])
def test_loads_beyond_the_threshold(name, load_index, when):
    rb, cfg = robot(name)
    run = Run(cfg)
    load = rb.loads[load_index]
    if when == "idle":  # the chain stands still under it, then moves a joint after it went
        profile = ((0.3, 0.0), (0.5, 1.0), (1.5, 1.0), (1.7, 0.0))
        goals = [Wait(2.0), MoveJoint(*rb.other, math.radians(36))]
    else:
        profile = ((0.3, 0.0), (0.6, 1.0), (60.0, 1.0))
        goals = [rb.first]
    run.session.sim.chains[load.chain].loads.append(
        ExternalLoad(load.chain, load.force_n, profile, load.unit, load.offset_mm))
    run.c.submit(goals)
    r = run.finish()
    assert r["stats"]["overloads"] >= 1, "the load must have tipped a ring, or the case says nothing"
    assert "internal error" not in str(r["fault"])
    assert_known_joints_right(r, cfg)
    assert run.checker.known_checks > 100  # the per-tick comparison really ran


# -- stuck actuators whose load cells lie ---------------------------------------------------------

@pytest.mark.parametrize("name", sorted(ROBOTS))
@pytest.mark.parametrize("start_s", [0.0, 0.5])
@pytest.mark.parametrize("bias_n", [40.0, -25.0])
def test_stuck_actuator_with_a_lying_load_cell(name, start_s, bias_n):
    rb, cfg = robot(name)
    run = Run(cfg)
    sim = run.session.sim
    sim.inject(PlantFault("stuck_actuator", start_s=start_s, node=rb.node))
    sim.inject(PlantFault("sensor_bias", start_s=start_s, node=rb.node, signal="tension_n", value=bias_n))
    run.c.submit([rb.first, *follow_up(rb)])
    r = run.finish()
    assert r["state"] == "FAULT" and "internal error" not in r["fault"]
    assert_known_joints_right(r, cfg)


# -- faults and clears in every phase of a move ---------------------------------------------------

def _enter_phase(run: Run, phase: str, ticks_in: int) -> None:
    assert run.until(lambda: run.c.state.endswith("_" + phase), 20.0), f"never reached {phase}"
    for _ in range(ticks_in):
        run.tick()


@pytest.mark.parametrize("name", sorted(ROBOTS))
@pytest.mark.parametrize("phase", PHASES)
@pytest.mark.parametrize("fault", ["estop", "node_silent"])
def test_fault_and_clear_in_every_phase(name, phase, fault):
    rb, cfg = robot(name)
    run = Run(cfg)
    run.c.submit([rb.first])
    _enter_phase(run, phase, 0 if phase == "VERIFY" else 3)
    chain = cfg.chain(rb.moved[0])
    if fault == "estop":
        run.c.request_estop()
    else:  # the moving joint's tendon node goes quiet for a while
        node = run.session.sim.nodes[chain.group_of_joint(rb.moved[1]).node_id]
        node.silenced = True
    assert run.until(lambda: run.c.top_state == "FAULT", 2.0)
    run.until(lambda: False, 0.2)
    # someone walks up to the held robot and turns the joint by hand: it gives if its ring is free
    sim = run.session.sim
    sim.inject(PlantFault("hand_turn", start_s=run.now_s, chain=rb.moved[0], joint=rb.moved[1], value=50.0))
    run.until(lambda: False, 0.1)
    turned = bool(sim.chains[rb.moved[0]].hand_turns)
    if phase == "ROTATE":
        assert turned, "mid-rotation the ring is free: the hand turn must have taken"
    if fault == "node_silent":
        node.silenced = False
        run.until(lambda: False, 0.2)
    run.c.request_clear_faults()
    assert run.until(run.idle, 10.0), f"not idle after the clear: {run.c.state} {run.c.fault_reason}"
    run.c.submit(follow_up(rb))
    r = run.finish()
    assert_known_joints_right(r, cfg)
    done = [g for g in r["goals"] if g["outcome"] == "done"]
    assert len(done) == 2, r["goals"]  # after the clear the robot works again, the uncertain joint included


# -- restarts from the journal in every phase ------------------------------------------------------

@pytest.mark.parametrize("name", sorted(ROBOTS))
@pytest.mark.parametrize("phase", PHASES)
def test_restart_from_the_journal_in_every_phase(name, phase, tmp_path):
    rb, cfg = robot(name)
    first = Run(cfg, {"state_dir": tmp_path})
    first.c.submit([rb.first])
    _enter_phase(first, phase, 0 if phase == "VERIFY" else 3)
    first.session.close()  # the daemon dies here; the robot keeps its state
    sim = first.session.sim
    dead_s = first.now_s + 0.5
    t = first.now_s
    # its watchdogs run out meanwhile, and someone turns the joint by hand (it gives if free)
    sim.inject(PlantFault("hand_turn", start_s=t + 0.2, chain=rb.moved[0], joint=rb.moved[1], value=50.0))
    while t < dead_s:
        sim.step(t)
        t += cfg.period_s
    if phase == "ROTATE":
        assert sim.chains[rb.moved[0]].hand_turns, "mid-rotation the ring is free: the hand turn must have taken"
    second = Run(cfg, {"state_dir": tmp_path, "sim_robot": sim, "sim_clock_offset_s": t,
                       "clear_node_faults_at_start": True})
    chain, j = rb.moved
    assert not second.c.estimate.known(chain, j), "a joint whose move began must be uncertain after a restart"
    second.c.submit([rb.first, *follow_up(rb)])
    r = second.finish()
    assert_known_joints_right(r, cfg)
    refused = [g for g in r["goals"] if g["outcome"] == "refused"]
    if rb.first.__class__ is Reconfigure or rb.first.joint == j:
        assert refused and "uncertain" in refused[0]["error"]  # an absolute target on it is refused
    assert [g["outcome"] for g in r["goals"][-2:]] == ["done", "done"]
