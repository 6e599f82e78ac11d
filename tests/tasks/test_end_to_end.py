"""The walking skeleton end to end: daemon code → virtual CAN → simulated firmware → back."""

from __future__ import annotations

import json
import math
import signal
import time

import pytest

from firmware_protocol import Frame
from plc_ctrl.shell import daemon
from plc_ctrl.config import load_config
from plc_ctrl.control.goals import MoveJoint, Reconfigure
from plc_ctrl.control.tasks import load_task

from tests.conftest import CONFIG_DIR, RealtimeDaemon, assert_angles_equal, config_path, lockstep

TARGET_DEG = [36, 72, 0, 288, 144]


@pytest.mark.slow
def test_demo_end_to_end_json(capsys, tmp_path):
    rc = daemon.main(["--config", str(config_path("five_unit_arm.yaml")), "--sim",
                      "--run", str(CONFIG_DIR / "tasks" / "arm_reconfigure.yaml"), "--json",
                      "--state-dir", str(tmp_path)])
    out = capsys.readouterr().out
    assert rc == 0
    r = json.loads(out)
    assert r["state"] == "STOPPED" and r["goals_done"] == 1 and r["goals_failed"] == 0
    assert_angles_equal(r["q_deg_estimated"], TARGET_DEG)
    assert_angles_equal(r["q_deg_true"], TARGET_DEG)
    for key in ("tip_mm", "ticks", "sim_s", "wall_s", "joint_states"):
        assert key in r
    assert r["ticks"] > 100 and r["sim_s"] > 1.0
    # per joint, the states it went through; joint 3 stays where it was
    moved = ["LOCKED", "LOOSENING", "FREE", "ROTATING", "LOCKING", "LOCKED"]
    assert r["joint_states"] == {"1": moved, "2": moved, "3": ["LOCKED"], "4": moved, "5": moved}
    # the event log and the journal land in the state dir
    events = [json.loads(line) for line in (tmp_path / "events.jsonl").read_text().splitlines()]
    kinds = [e["event"] for e in events]
    assert kinds.count("joint_locked") == 4 and "goal_done" in kinds
    rotations = [e["delta_deg"] for e in events if e["event"] == "joint_rotate"]
    assert rotations == [36.0, 72.0, -72.0, 144.0]  # 288° goes the short way, as -72°
    journal = json.loads((tmp_path / "journal.json").read_text())
    assert_angles_equal(journal["q_deg"]["arm"], TARGET_DEG)
    assert journal["in_motion"] == {} and journal["uncertain"] == {}


@pytest.mark.slow
def test_demo_tip_matches_forward_kinematics():
    from plc_ctrl.model.kinematics import chain_fk

    cfg = load_config(config_path("five_unit_arm.yaml"))
    task = load_task(CONFIG_DIR / "tasks" / "arm_reconfigure.yaml", cfg)
    r, _, _ = lockstep(cfg, task.goals)
    _, p = chain_fk([math.radians(q) for q in TARGET_DEG], 30.0, math.radians(30.0))
    assert r["tip_mm"] == pytest.approx(list(p), abs=1e-3)


@pytest.mark.slow
def test_demo_invariants_hold_on_every_tick():
    cfg = load_config(config_path("five_unit_arm.yaml"))
    task = load_task(CONFIG_DIR / "tasks" / "arm_reconfigure.yaml", cfg)
    r, _, chk = lockstep(cfg, task.goals)
    assert r["state"] == "STOPPED"
    assert chk.ticks == r["ticks"]
    assert chk.shaft_moves > 100  # the shaft really turned, under the check
    assert chk.tendon_setpoints > 1000
    assert 30.0 <= chk.max_commanded_tension_n <= 60.0


@pytest.mark.slow
@pytest.mark.parametrize("config,chain,joint,q_deg", [
    ("five_unit_arm.yaml", "arm", 2, 324),
    ("gripper.yaml", "right", 3, 36),
    ("pipe_robot.yaml", "pipe", 16, 108),
])
def test_one_joint_move_on_each_shipped_config(config, chain, joint, q_deg):
    cfg = load_config(config_path(config))
    r, session, chk = lockstep(cfg, [MoveJoint(chain, joint, math.radians(q_deg))])
    assert r["state"] == "STOPPED" and r["goals_failed"] == 0, r["fault"]
    est = session.controller.q_deg()
    true = session.sim.q_deg()
    for c in cfg.chains:
        want = [math.degrees(q) for q in c.initial_q_rad]
        if c.name == chain:
            want[joint - 1] = q_deg
        assert_angles_equal(est[c.name], want)
        assert_angles_equal(true[c.name], want)
    assert chk.shaft_moves > 0
    assert r["all_locked"]


@pytest.mark.slow
def test_shipped_tasks_run_on_their_configs():
    pairs = [("gripper.yaml", "gripper_fingertip.yaml"), ("pipe_robot.yaml", "pipe_front.yaml")]
    for config, task_file in pairs:
        cfg = load_config(config_path(config))
        task = load_task(CONFIG_DIR / "tasks" / task_file, cfg)
        r, _, _ = lockstep(cfg, task.goals)
        assert r["state"] == "STOPPED" and r["goals_done"] == len(task.goals), (config, r["fault"])


def _frame_log(cfg, goals):
    frames: list[tuple[float, int, bytes]] = []

    def record(session, now_s, frames_out):
        frames.extend((now_s, f.can_id, f.data) for f in frames_out)

    r, session, _ = lockstep(cfg, goals, hooks=[record])
    return frames, r


@pytest.mark.slow
def test_determinism_identical_frame_sequence():
    cfg = load_config(config_path("five_unit_arm.yaml"))
    goals = [Reconfigure("arm", tuple(math.radians(q) for q in TARGET_DEG))]
    a, ra = _frame_log(cfg, goals)
    b, rb = _frame_log(cfg, goals)
    assert len(a) > 5000
    assert a == b
    assert ra["ticks"] == rb["ticks"]


def test_determinism_controller_alone_same_inputs_same_outputs():
    """Controller.step reads no clock: replaying the recorded inputs gives the same outputs."""
    from plc_ctrl.control.controller import Controller

    cfg = load_config(config_path("gripper.yaml"))
    inputs: list[tuple[float, list[Frame]]] = []
    outputs: list[list[Frame]] = []

    def record(session, now_s, frames_out):
        outputs.append(list(frames_out))

    class Tap:
        def __init__(self, session):
            self.inner = session.host_port.recv_all
            session.host_port.recv_all = self

        def __call__(self):
            got = self.inner()
            inputs.append(got)
            return got

    from plc_ctrl.shell.session import Session, SessionOptions, run_lockstep

    session = Session(cfg, SessionOptions())
    Tap(session)
    session.hooks.append(record)
    session.submit([MoveJoint("left", 2, math.radians(-36))])
    run_lockstep(session, 60)
    session.close()
    replay = Controller(cfg)
    replay.submit([MoveJoint("left", 2, math.radians(-36))])
    period = cfg.period_s
    for k, frames in enumerate(inputs):
        assert replay.step(k * period, frames) == outputs[k], f"tick {k}"
        if replay.state == "IDLE" and not replay.busy:  # the shell's stop, as run_lockstep does it
            replay.request_stop()
    assert replay.state == "STOPPED"
    assert_angles_equal(replay.q_deg()["left"], [0, 324, 0])


@pytest.mark.slow
def test_realtime_daemon_sigterm_exits_cleanly_all_locked(tmp_path):
    d = RealtimeDaemon(tmp_path, "--config", str(config_path("five_unit_arm.yaml")))
    d.wait_for('"event": "ready"')
    time.sleep(1.0)  # about a second of real time
    d.signal(signal.SIGTERM)
    r = d.finish()
    assert r["state"] == "STOPPED"
    assert r["all_locked"] is True
    assert r["robot_states"][-2:] == ["STOPPING", "STOPPED"]
    loop = r["loop"]
    assert loop["ticks"] >= 200  # ≈ 1 s at 250 Hz, plus start-up
    assert loop["period_ms"] == 4.0


def test_daemon_bad_config_exits_2_with_message(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\ncontrol_rate_hz: 250\n")
    rc = daemon.main(["--config", str(bad), "--sim"])
    assert rc == 2
    err = capsys.readouterr().err
    assert f"{bad}: bus: missing required key" in err


def test_daemon_bad_task_exits_2_with_message(tmp_path, capsys):
    bad = tmp_path / "task.yaml"
    bad.write_text("name: t\nsteps:\n  - reconfigure: {chain: arm, q_deg: [0, 0, 40, 0, 0]}\n")
    rc = daemon.main(["--config", str(config_path("five_unit_arm.yaml")), "--sim", "--run", str(bad)])
    assert rc == 2
    err = capsys.readouterr().err
    assert "steps[0].reconfigure.q_deg[2]: must be a multiple of 36° (a tooth), got 40" in err


@pytest.mark.slow
@pytest.mark.parametrize("config", [p.name for p in sorted(CONFIG_DIR.glob("*.yaml"))])
def test_every_shipped_config_moves_the_last_joint_of_every_chain(config):
    """Golden batch over every shipped config: one tooth on each chain's last joint, all checked."""
    cfg = load_config(config_path(config))
    goals = [MoveJoint(c.name, c.n_joints, c.initial_q_rad[-1] + c.tooth_rad) for c in cfg.chains]
    r, session, chk = lockstep(cfg, goals)
    assert r["state"] == "STOPPED" and r["goals_done"] == len(goals), r["fault"]
    for c in cfg.chains:
        want = [math.degrees(q) for q in c.initial_q_rad]
        want[-1] += 360.0 / c.teeth
        assert_angles_equal(session.controller.q_deg()[c.name], want)
        assert_angles_equal(session.sim.q_deg()[c.name], want)
    assert chk.shaft_moves > 0


@pytest.mark.slow
def test_determinism_with_seeded_bus_faults_same_frames_and_same_event_log():
    """Same config + task + seed → the identical frame sequence and event log (virtual timestamps),
    even with random frame drops injected on the bus."""
    from plc_ctrl.sim.faultbus import Drop, by_message
    from plc_ctrl.shell.session import Session, SessionOptions, run_lockstep
    from plc_ctrl.sim.scenario import Scenario

    cfg = load_config(config_path("gripper.yaml"))
    scenario = Scenario("drops", "", 42, (Drop(match=by_message("TendonStatus"), rate=0.1, direction="rx"),), (), (), ())

    def run_once():
        frames, events = [], []
        session = Session(cfg, SessionOptions(scenario=scenario))
        session.hooks.append(lambda s, t, out: frames.extend((t, f.can_id, f.data) for f in out))
        orig = session._handle_events
        session._handle_events = lambda evs: (events.extend(evs), orig(evs))
        session.submit([MoveJoint("left", 1, math.radians(72)), MoveJoint("right", 2, math.radians(-36))])
        r = run_lockstep(session, 60.0)
        session.close()
        return frames, events, r

    f1, e1, r1 = run_once()
    f2, e2, r2 = run_once()
    assert r1["state"] == "STOPPED", r1["fault"]
    assert r1["injected"]["dropped"] > 10  # the drops really happened
    # and the host counted them, as gaps in the rolling status counters
    # (a drop after a node's last received status is not seen as a gap yet: at most one per node)
    gaps = sum(n["status_counter_gaps"] for n in r1["nodes"].values())
    assert r1["injected"]["dropped"] - 6 <= gaps <= r1["injected"]["dropped"]
    assert f1 == f2
    assert e1 == e2
    assert any(e["event"] == "joint_locked" for e in e1)


def test_hardware_bus_that_cannot_open_is_a_clear_error(capsys):
    rc = daemon.main(["--config", str(config_path("five_unit_arm.yaml")), "--interface", "nosuch", "--channel", "x"])
    assert rc == 1
    err = capsys.readouterr().err  # (after the event log's session_start line)
    assert err.splitlines()[-1].startswith("plcd: cannot start: nosuch channel x: ") and "Traceback" not in err
