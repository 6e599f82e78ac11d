"""The soak in the suite: tools/soak.py for 10^4 ticks on every shipped robot.

Random on-tooth goals, stiffness changes and declared loads (dry-run first, the simulator
carrying the load), bus fault episodes (drop, delay, duplicate, reorder), a clear after every
fault, set_estimate from the simulator's truth now and then — the invariants checked on every
tick. Asserted: they held, no internal error, every known joint equals the simulator's at the
end, and the run really exercised things (goals of several kinds done, a fault and its clear,
frames the bus faults touched). The long run: ``python tools/soak.py`` (10^6 ticks per robot).
"""

from __future__ import annotations

import can
import pytest

from firmware_protocol import Frame
from plc_ctrl.io.bus import new_virtual_channel, to_message
from plc_ctrl.sim.faultbus import Delay, Drop

from tests.conftest import SHIPPED_CONFIGS, config_path, load_tool

soak = load_tool("soak")

TICKS = 10_000


@pytest.mark.slow
@pytest.mark.parametrize("config", SHIPPED_CONFIGS)
def test_soak_holds_the_invariants_and_exercises_the_robot(config):
    r = soak.soak(config, TICKS, seed=1)
    assert r["failure"] is None, r["failure"]  # invariants every tick, no internal error, known joints right
    assert not any(reason.startswith("internal error") for reason in r["fault_reasons"])
    assert r["ticks"] == TICKS and r["invariants"]["ticks"] >= TICKS
    assert r["known_joints_at_end"]["checked"] > 0 and r["known_joints_at_end"]["wrong"] == []
    assert r["invariants"]["known_checks"] > 500 and r["invariants"]["shaft_moves"] > 1000  # one joint: ~900
    # it really did things
    assert r["goals"]["done"] >= 8, r["goals"]
    kinds_done = {k for k, outcomes in r["goals"]["by_kind"].items() if outcomes.get("done")}
    assert len(kinds_done & {"move_joint", "reconfigure", "rotate_joint"}) >= 2, r["goals"]["by_kind"]
    assert r["faults"] >= 1 and r["clears"] >= 1, r["fault_reasons"]
    assert r["state_at_end"] == "IDLE"  # every fault was cleared and the robot came back
    assert sum(r["bus"]["injected"].values()) > 50, r["bus"]


def test_the_soak_sees_a_joint_the_world_turned_unseen():
    """A known, locked joint of the simulator turned by a tooth behind the host's back: the soak
    must fail, naming it (the checker compares every known joint on every tick)."""
    done = []

    def turn_unseen(session, now_s, frames_out):
        c, sim = session.controller, session.sim
        if done or now_s < 2.0:
            return
        for name, chain in sim.chains.items():
            for j in range(1, chain.cfg.n_joints + 1):
                if (c.joints[(name, j)].state == "LOCKED" and c.estimate.known(name, j) and chain.engaged[j - 1]
                        and (name, j) not in c.estimate.in_motion):
                    chain.q_rad[j - 1] += chain.cfg.tooth_rad
                    done.append((name, j))
                    return

    r = soak.soak("five_unit_arm.yaml", 2000, seed=1, hooks=[turn_unseen])
    assert done
    assert r["failure"] is not None and "known at" in r["failure"], r["failure"]


def _pair():
    ch = new_virtual_channel("soaktest")
    host = can.Bus(interface="virtual", channel=ch, receive_own_messages=False)
    peer = can.Bus(interface="virtual", channel=ch, receive_own_messages=False)
    return host, peer


def test_an_episode_lets_go_of_what_it_held_when_it_ends():
    host, peer = _pair()
    now = [0.0]
    bus = soak.EpisodeBus(host, lambda: now[0])
    try:
        bus.begin([Delay(seconds=10.0, direction="both", start_s=0.0, end_s=1.0)], seed=1, end_s=1.0)
        for i in range(3):
            peer.send(to_message(Frame(0x100 + i, bytes([i]))))
            bus.send(to_message(Frame(0x200 + i, bytes([i]))))
        assert bus.recv(0.0) is None and peer.recv(0.0) is None  # all held back
        now[0] = 1.0
        bus.pump()  # the episode is over
        assert not bus.active
        got = [bus.recv(0.0) for _ in range(4)]
        assert [m.arbitration_id for m in got[:3]] == [0x100, 0x101, 0x102] and got[3] is None
        sent = [peer.recv(0.0) for _ in range(4)]
        assert [m.arbitration_id for m in sent[:3]] == [0x200, 0x201, 0x202] and sent[3] is None
        assert bus.injected["delayed"] == 6 and bus.injected["released"] == 6
    finally:
        bus.shutdown()
        peer.shutdown()


def test_between_episodes_frames_pass_untouched():
    host, peer = _pair()
    bus = soak.EpisodeBus(host, lambda: 0.0)
    try:
        bus.begin([Drop(start_s=0.0, end_s=0.5)], seed=1, end_s=0.5)
        peer.send(to_message(Frame(0x101, b"\x01")))
        assert bus.recv(0.0) is None  # dropped
        bus.end()
        peer.send(to_message(Frame(0x102, b"\x02")))
        assert bus.recv(0.0).arbitration_id == 0x102
        assert bus.injected == {"dropped": 1}
    finally:
        bus.shutdown()
        peer.shutdown()


def test_soak_cli_checks_its_arguments(capsys):
    assert soak.main(["--ticks", "0"]) == 2
    assert soak.main(["--config", "no_such_robot.yaml"]) == 2
    err = capsys.readouterr().err
    assert "--ticks must be at least 1" in err and "no such config 'no_such_robot.yaml'" in err


# -- the soak's operator puts a stiffness step's load on once the step is done --------------------

def _pipe_session(hooks):
    from plc_ctrl.config import load_config
    from plc_ctrl.shell.session import Session, SessionOptions

    cfg = load_config(config_path("pipe_robot.yaml"))
    session = Session(cfg, SessionOptions())
    session.synchronous_journal = True
    session.hooks.extend(hooks)
    return cfg, session


def _run(session, cfg, k: int, seconds: float) -> int:
    for _ in range(int(seconds / cfg.period_s)):
        session.tick(k * cfg.period_s)
        k += 1
    return k


@pytest.mark.slow
def test_a_stiffness_steps_load_comes_on_when_the_step_is_done():
    """Found by the 10^6-tick soak of the pipe robot: a step making the rear slack declared a tip
    load (3.6 N; the dry run checks it with the tensions after the change, where a slack group
    holds nothing). Put on as the step started, it met the rear still locked at 45 N: a lever of
    ~400 mm tipped all thirteen rings, the tendon stretched to ~260 N, OVER_TENSION latched, and
    with the load still on every clear latched it again — goals stopped for good. The operator
    puts the load on once the robot is set for it."""
    from plc_ctrl.control.goals import SLACK, DeclaredLoad, SetStiffness

    mirror = soak.LoadMirror()
    cfg, session = _pipe_session([mirror])
    c = session.controller
    try:
        k = _run(session, cfg, 0, 1.0)
        assert c.state == "IDLE"
        load = DeclaredLoad("pipe", (-3.36, -1.21, -0.49), 0)
        goal = SetStiffness("pipe", ("rear", "j14", "j16"), SLACK, "t", load=load)
        soak.dry_run_from(c).step(goal)  # the dry run accepts it (a PlanError otherwise)
        session.submit([goal])
        k = _run(session, cfg, k, 0.1)
        assert c.state.startswith("EXECUTING_STIFFNESS") and session.sim.chains["pipe"].loads == []
        _run(session, cfg, k, 3.0)
        assert c.state == "IDLE" and c.fault_reason is None and c.goal_records[-1]["outcome"] == "done"
        assert [ld.force_n for ld in session.sim.chains["pipe"].loads] == [load.force_n] and mirror.deferred == 1
    finally:
        session.close()
