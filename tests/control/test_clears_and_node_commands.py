"""What the controller-core rework found on the way: the stall after a clear, a lost ENABLE or
DISABLE, duplicated status frames."""

from __future__ import annotations

import math

import can

from firmware_protocol import Command, NodeState, frame_id
from plc_ctrl.config import load_config
from plc_ctrl.control.goals import MoveJoint, RotateJoint, Wait
from plc_ctrl.sim.faultbus import Duplicate, by_message
from plc_ctrl.shell.session import Session, SessionOptions, run_lockstep
from plc_ctrl.sim.faults import PlantFault
from plc_ctrl.sim.scenario import Scenario

from tests.conftest import InvariantChecker, assert_angles_equal, config_path
import pytest

R = math.radians


class DropCommands:
    """Wraps the host's bus: drops the first ``count`` NodeCommand frames ``command`` to ``node``."""

    def __init__(self, inner: can.BusABC, node: int, command: Command, count: int = 1):
        self.inner, self.id, self.data, self.left = inner, frame_id("NodeCommand", node), bytes([int(command)]), count
        self.dropped = 0

    def send(self, msg: can.Message, timeout=None):
        if msg.arbitration_id == self.id and bytes(msg.data) == self.data and self.left:
            self.left -= 1
            self.dropped += 1
            return
        self.inner.send(msg, timeout)

    def recv(self, timeout=None):
        return self.inner.recv(timeout)

    def shutdown(self):
        self.inner.shutdown()


def logged(session):
    events = []
    orig = session._handle_events
    session._handle_events = lambda evs: (events.extend(evs), orig(evs))
    return events


@pytest.mark.slow
def test_after_an_estop_and_a_clear_the_next_move_runs():
    cfg = load_config(config_path("five_unit_arm.yaml"))
    session = Session(cfg, SessionOptions())
    chk = InvariantChecker(cfg)
    session.hooks.append(chk)
    c = session.controller
    session.submit([MoveJoint("arm", 2, R(108))])
    k = 0
    while not c.state.endswith("ROTATE") or c.q_deg()["arm"][1] < 40.0:
        session.tick(k * cfg.period_s)
        k += 1
    c.request_estop()
    session.tick(k * cfg.period_s)
    k += 1
    c.request_clear_faults()  # at once: the nodes' heartbeats do not show the e-stop yet
    while c.top_state != "IDLE" or c.busy:
        session.tick(k * cfg.period_s)
        k += 1
        assert k < 5000, c.fault_reason
    # a known joint moves (it used to stall: the shaft fought the relock's back-drive); the joint
    # stopped mid-turn is uncertain: an absolute target on it is refused, a relative turn runs
    c.submit([MoveJoint("arm", 4, R(72)), MoveJoint("arm", 2, R(0)), RotateJoint("arm", 2, R(36))])
    r = run_lockstep(session, 60.0)
    session.close()
    assert r["state"] == "STOPPED", r["fault"]
    assert [g["outcome"] for g in r["goals"]][-3:] == ["done", "refused", "done"]
    assert r["uncertain_joints"] == [2]
    assert_angles_equal(r["q_deg_true"][2:], [0, 72, 0])
    assert r["sim"]["ambiguous_shaft_moves"] == 0


def test_a_lost_enable_is_sent_again():
    cfg = load_config(config_path("five_unit_arm.yaml"))
    wrap = {}
    session = Session(cfg, SessionOptions(wrap_host_bus=lambda b: wrap.setdefault("w", DropCommands(b, 3, Command.ENABLE))))
    events = logged(session)
    session.submit([MoveJoint("arm", 3, R(36))])
    r = run_lockstep(session, 20.0)
    session.close()
    assert wrap["w"].dropped == 1
    assert r["state"] == "STOPPED" and r["goals_done"] == 1, r["fault"]
    retries = [e for e in events if e["event"] == "enable_retry"]
    assert [e["node"] for e in retries] == [3]


def test_at_stop_plcd_waits_until_every_node_is_disabled_and_names_one_that_is_not():
    cfg = load_config(config_path("five_unit_arm.yaml"))
    # the first DISABLE to node 2 is lost: sent again, and the stop still ends with every node disabled
    session = Session(cfg, SessionOptions(wrap_host_bus=lambda b: DropCommands(b, 2, Command.DISABLE, count=1)))
    session.submit([Wait(0.1)])
    r = run_lockstep(session, 20.0)
    session.close()
    assert r["state"] == "STOPPED"
    assert all(n.state == NodeState.PRE_OPERATIONAL for n in session.sim.nodes.values())
    # every DISABLE to node 2 lost: the stop is bounded, and says which node stayed OPERATIONAL
    session = Session(cfg, SessionOptions(wrap_host_bus=lambda b: DropCommands(b, 2, Command.DISABLE, count=10**6)))
    events = logged(session)
    session.submit([Wait(0.1)])
    r = run_lockstep(session, 20.0)
    session.close()
    assert r["state"] == "STOPPED"
    late = [e for e in events if e["event"] == "nodes_not_disabled"]
    assert late and late[0]["nodes"] == ["node 2 (j2) is still OPERATIONAL"]
    stop_t = [e["t"] for e in events if e["event"] == "stopped"][0]
    begin_t = [e["t"] for e in events if e["event"] == "goal_done"][0]
    assert stop_t - begin_t <= cfg.safety.stop_timeout_s + 0.05


def test_a_duplicated_status_frame_is_dropped_not_counted_as_255_lost():
    cfg = load_config(config_path("five_unit_arm.yaml"))
    dup = Duplicate(match=by_message("TendonStatus"), rate=0.3, direction="rx")
    session = Session(cfg, SessionOptions(scenario=Scenario("dup", "", 5, (dup,), (), (), ())))
    # and a one-sample tension spike that arrives twice must not look like a tendon lost
    session.sim.inject(PlantFault("sensor_spike", start_s=1.0, node=3, signal="tension_n", value=-35.0))
    session.submit([MoveJoint("arm", 5, R(36)), Wait(1.0)])
    r = run_lockstep(session, 20.0)
    session.close()
    assert r["state"] == "STOPPED", r["fault"]
    assert r["injected"]["duplicated"] > 50
    assert r["stats"]["stale_frames"] == r["injected"]["duplicated"]
    assert all(n["status_counter_gaps"] == 0 for n in r["nodes"].values())


def test_plc_output_cut_short_by_its_reader_is_no_traceback(tmp_path, monkeypatch, capsys):
    """`plc check-task … | head -1`: the reader leaves early and the next write raises
    BrokenPipeError; plc ends quietly (exit 0) instead of a traceback."""
    from plc_ctrl.commands import cli

    from tests.conftest import CONFIG_DIR

    sink = open(tmp_path / "out", "w")

    class ClosedPipe:
        def write(self, text):
            raise BrokenPipeError(32, "Broken pipe")

        def flush(self):
            pass

        def fileno(self):
            return sink.fileno()

    monkeypatch.setattr("sys.stdout", ClosedPipe())
    rc = cli.main(["check-task", "--config", str(CONFIG_DIR / "five_unit_arm.yaml"),
                   str(CONFIG_DIR / "tasks" / "arm_joint1_circle.yaml")])
    assert rc == 0
    sink.close()


class PipeLockstep:
    """The pipe robot in lockstep, ticked by hand: ``run(seconds)``."""

    def __init__(self, *hooks):
        self.cfg = load_config(config_path("pipe_robot.yaml"))
        self.session = Session(self.cfg, SessionOptions())
        self.session.synchronous_journal = True
        self.session.hooks.extend(hooks)
        self.c, self.chain = self.session.controller, self.session.sim.chains["pipe"]
        self.k = 0

    def run(self, seconds: float) -> None:
        for _ in range(int(seconds / self.cfg.period_s)):
            self.session.tick(self.k * self.cfg.period_s)
            self.k += 1


@pytest.mark.slow
def test_a_clear_that_cannot_hold_says_what_latched_the_node_again():
    """A load the rear tendon cannot hold tips its rings and latches OVER_TENSION; cleared with
    the load still on, the held actuator cannot ease the tendon and the node latches again on
    every clear. The fault names that, with the tension, and what to do — not the start-up
    advice ("from before … start plcd with --clear-faults"). With the load off the clear holds."""
    from plc_ctrl.sim.loads import ExternalLoad

    p = PipeLockstep()
    cfg, session, c, chain, run = p.cfg, p.session, p.c, p.chain, p.run
    try:
        run(1.0)
        assert c.state == "IDLE"
        chain.loads = [ExternalLoad("pipe", (-8.0, 0.0, 0.0), unit=8)]  # sideways, ~200 mm above the rear's base
        run(0.1)
        assert c.state == "FAULT" and session.sim.nodes[1].state == NodeState.FAULT
        c.request_clear_faults()
        run(cfg.safety.connect_timeout_s + 0.5)
        assert c.state == "FAULT"
        assert ("node 1 (rear) is in FAULT with faults ['OVER_TENSION'] again after the clear: what latched it is "
                "still there (its tendon reads ") in c.fault_reason
        assert ("above its max_tension_n 80 N: a held actuator cannot ease it; take the load off the robot, or "
                "slacken that tendon by hand, then clear)") in c.fault_reason
        chain.loads = []
        c.request_clear_faults()
        run(2.0)
        assert c.state == "IDLE", c.fault_reason
    finally:
        session.close()


@pytest.mark.slow
def test_a_group_is_not_softened_below_what_holds_the_shafts_wind_up():
    """Found by the pipe robot's soak: the shaft was left wound to 288 N·mm against its locked
    joints (what a 30 N ring holds) and a stiffness step took j16 to 10.7 N, whose teeth hold
    103 N·mm. The ring climbed its flanks, the tendon watch saw tipping, the tension fell below
    engage ('tendon snapped?') and every start-up after a clear failed to lock it at 10.7 N
    again, for good. The step is refused instead, naming the tension that would hold."""
    from plc_ctrl.control.goals import SetStiffness

    p = PipeLockstep(InvariantChecker(load_config(config_path("pipe_robot.yaml"))))
    cfg, session, c, chain, run = p.cfg, p.session, p.c, p.chain, p.run
    try:
        run(1.0)
        chain.twist_rad = 0.144  # wound up against the locked rings (each at 40-45 N holds it)
        chain._settled = None
        run(0.5)
        assert c.state == "IDLE" and c.robot.shaft_torque(cfg.chains[0]) == 288.0
        session.submit([SetStiffness("pipe", ("j16",), 10.7, "t"), SetStiffness("pipe", ("j16",), 38.0, "t2")])
        run(3.0)
        assert c.state == "IDLE" and c.fault_reason is None
        refused, done = c.goal_records[-2:]
        assert refused["outcome"] == "refused" and refused["error"] == (
            "chain 'pipe': group 'j16' at 10.7 N would hold 103 N·mm on joint 16; the shaft is wound to 288 N·mm "
            "(× safety 1.25): its ring would climb its flanks and could slip a tooth; 37.6 N would hold it")
        assert done["outcome"] == "done" and c.robot.programmed_tensions()["j16"] == 38.0  # that one holds it
    finally:
        session.close()


def test_a_soft_group_found_free_with_its_joint_off_tooth_is_locked_firm_enough_to_seat():
    """Found by the bench's soak: after a fault the soft (15 N) group was found below engage with
    its ring off its tooth (an outage mid-move). Locked again at 15 N, the ring cammed home
    against the shaft it wound up, hung on its flanks, the tendon chattered at engage and never
    reached 15 N: 'did not lock at start-up' after every clear, for good. A group with an
    uncertain joint is locked at least at its lock_tension_min_n."""
    from plc_ctrl.control.goals import SetStiffness

    cfg = load_config(config_path("bench_single_unit.yaml"))
    session = Session(cfg, SessionOptions())
    session.synchronous_journal = True
    c, chain, node = session.controller, session.sim.chains["bench"], session.sim.nodes[1]
    k = 0

    def run(seconds: float) -> None:
        nonlocal k
        for _ in range(int(seconds / cfg.period_s)):
            session.tick(k * cfg.period_s)
            k += 1

    try:
        run(1.0)
        session.submit([SetStiffness("bench", ("j1",), 15.0, "soft")])
        run(1.5)
        assert c.state == "IDLE" and c.robot.programmed_tensions()["j1"] == 15.0
        node.silenced = True  # an outage: the host holds everything
        run(0.2)
        assert c.state == "FAULT"
        node.silenced = False
        node.position_mm = node.target_mm = 2.49  # the tendon let go below engage (9.8 N) …
        chain.q_rad[0] = R(81.77)  # … and the ring turned off its tooth
        chain._settled = None
        run(0.2)
        c.request_clear_faults()
        run(3.0)
        assert c.state == "IDLE", c.fault_reason
        assert c.robot.programmed_tensions()["j1"] == cfg.group("j1").lock_tension_min_n
        assert chain.engaged[0] and abs(math.degrees(chain.q_rad[0]) - 72.0) < 1e-6  # seated on its tooth
        assert not c.estimate.known("bench", 1)  # found free: still uncertain
    finally:
        session.close()
