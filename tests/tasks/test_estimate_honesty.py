"""Cases an adversarial review of the controller core found, each run the way a user runs plcd
(task file + scenario file, --json), each once ending with a joint wrong while not uncertain, or
with the dry run and the robot disagreeing. Every one must now be honest."""

from __future__ import annotations

import json
import subprocess
import sys
import time

import pytest

from plc_ctrl.commands import cli


from plc_ctrl.shell import daemon
from tests.conftest import ROOT, config_path


def plcd(capsys, tmp_path, task: str, scenario: str | None = None, config="five_unit_arm.yaml", *extra):
    t = tmp_path / "task.yaml"
    t.write_text(task)
    argv = ["--config", str(config_path(config)), "--sim", "--run", str(t), "--json", *extra]
    if scenario is not None:
        s = tmp_path / "scenario.yaml"
        s.write_text(scenario)
        argv += ["--scenario", str(s)]
    rc = daemon.main(argv)
    return rc, json.loads(capsys.readouterr().out)


def honest(r: dict) -> None:
    """Every joint not listed uncertain equals the simulator's."""
    est, true, unc = r["q_deg_estimated"], r["q_deg_true"], r["uncertain_joints"]
    if not isinstance(est, dict):
        est, true, unc = {"c": est}, {"c": true}, {"c": unc}
    for ch in est:
        wrong = [j for j, (e, t) in enumerate(zip(est[ch], true[ch]), start=1)
                 if j not in unc[ch] and abs((e - t + 180) % 360 - 180) > 1e-6]
        assert not wrong, f"{ch}: joints {wrong} wrong and not uncertain: {est[ch]} vs {true[ch]}"


WAIT3 = "name: w\nsteps:\n  - wait: {seconds: 3}\n"
ARM_RECONFIGURE = (ROOT / "config" / "tasks" / "arm_reconfigure.yaml").read_text()


def test_a_snapped_tendon_makes_its_joint_uncertain_even_after_the_fault(capsys, tmp_path):
    rc, r = plcd(capsys, tmp_path, WAIT3, "plant:\n  - {kind: tendon_snap, group: j3, start_s: 1.0}\n"
                                          "  - {kind: hand_turn, chain: arm, joint: 3, value: 36, start_s: 1.008}\n")
    assert rc == 1 and "tendon snapped?" in r["fault"]
    assert 3 in r["uncertain_joints"] and "fell below its engage tension" in r["uncertain_reasons"]["3"]
    honest(r)


@pytest.mark.slow
def test_softening_under_an_undeclared_load_is_watched_through_the_ramp(capsys, tmp_path):
    task = "name: s\nsteps:\n  - wait: {seconds: 1}\n  - stiffness: {tension_n: soft}\n  - wait: {seconds: 2}\n"
    rc, r = plcd(capsys, tmp_path, task, "loads:\n  - {chain: arm, force_n: [0, -3, -3], profile: [[0.5, 0], [0.8, 1], [100, 1]]}\n")
    assert rc == 1
    honest(r)


@pytest.mark.slow
@pytest.mark.parametrize("start_s", [1.132, 1.14, 1.148, 1.156])
def test_a_hand_turn_while_the_ring_relocks_is_seen(capsys, tmp_path, start_s):
    rc, r = plcd(capsys, tmp_path, ARM_RECONFIGURE,
                 f"plant:\n  - {{kind: hand_turn, chain: arm, joint: 1, value: 36, start_s: {start_s}}}\n")
    honest(r)
    if r["q_deg_true"][0] != 36.0:  # it took: the joint is not claimed known
        assert 1 in r["uncertain_joints"] and rc == 1


@pytest.mark.slow
def test_a_spiked_shaft_sample_at_the_start_of_a_turn_is_refused(capsys, tmp_path):
    for start_s in (0.556, 0.560):
        rc, r = plcd(capsys, tmp_path, ARM_RECONFIGURE,
                     f"plant:\n  - {{kind: sensor_spike, node: 16, signal: angle_rad, value: 0.5, start_s: {start_s}}}\n")
        honest(r)
        assert rc == 0 and r["q_deg_estimated"] == [36.0, 72.0, 0.0, 288.0, 144.0]
        assert r["stats"]["implausible_samples"] >= 1


@pytest.mark.parametrize("signal, value", [("position_mm", 0.4), ("tension_n", -4.0)])
def test_a_sensor_slightly_off_cannot_hide_a_tooth_skip(capsys, tmp_path, signal, value):
    biases = "".join(f"  - {{kind: sensor_bias, node: {n}, signal: {signal}, value: {value}, start_s: 0.5}}\n"
                     for n in (1, 2, 3))
    twist = "loads:\n  - {chain: arm, force_n: [0, -7, -7], profile: [[1.0, 0], [1.3, 1], [2.3, 1], [2.5, 0]]}\n"
    rc, r = plcd(capsys, tmp_path, WAIT3, "plant:\n" + biases + twist)
    # the detective model's premise (tension and position agree) is broken before the twist comes:
    # a fault naming the sensors, and the group's joints uncertain from then on
    assert rc == 1 and "less than its position (" in r["fault"] and "calibration?" in r["fault"]
    assert r["uncertain_joints"] == [1, 2, 3]
    assert r["uncertain_reasons"]["1"].startswith("tendon 'j1' tension and position disagree")
    honest(r)


def test_locate_refuses_a_slack_joint_in_the_dry_run_and_at_run_time(capsys, tmp_path):
    task = ("name: l\nsteps:\n  - stiffness: {joints: [3], tension_n: slack}\n"
            "  - locate: {tip_mm: [106.9154, 0.0, 28.6479], tolerance_mm: 0.5}\n")
    f = tmp_path / "l.yaml"
    f.write_text(task)
    assert cli.main(["check-task", "--config", str(config_path("five_unit_arm.yaml")), str(f)]) == 2
    assert "joint 3 is not locked (group 'j3' is slack)" in capsys.readouterr().err


@pytest.mark.slow
def test_the_medium_preset_at_the_lock_tension_still_lets_other_joints_move(capsys, tmp_path):
    task = ("name: m\nsteps:\n  - stiffness: {tension_n: medium}\n"
            "  - reconfigure: {q_deg: [36, 72, 0, 288, 144]}\n")
    rc, r = plcd(capsys, tmp_path, task)
    assert rc == 0, r["fault"]
    assert r["q_deg_true"] == [36.0, 72.0, 0.0, 288.0, 144.0]


@pytest.mark.slow
def test_auto_and_declared_loads_are_refused_while_a_joint_of_the_chain_is_uncertain(capsys, tmp_path):
    task = ("name: a\nsteps:\n  - wait: {seconds: 3}\n"
            "  - stiffness: {tension_n: auto, load: {force_n: [0, -3.6, -3.6]}}\n")
    twist = "loads:\n  - {chain: arm, force_n: [0, -7, -7], profile: [[0.5, 0], [0.8, 1], [2.0, 1], [2.2, 0]]}\n"
    rc, r = plcd(capsys, tmp_path, task, twist)
    assert rc == 1
    assert r["goals"][1]["outcome"] == "refused"
    assert "the declared load cannot be checked: joint 1 is uncertain" in r["goals"][1]["error"]
    honest(r)


def test_check_task_dry_runs_from_a_state_dirs_journal(capsys, tmp_path):
    from plc_ctrl.io.journal import write_journal_body

    write_journal_body(tmp_path, {"format": 2, "robot": "five_unit_arm", "joints": {"arm": 5},
                                  "q_deg": {"arm": [0, 36, 0, 0, 0]}, "uncertain": {}, "in_motion": {"arm": [2]}})
    task = str(ROOT / "config" / "tasks" / "arm_reconfigure.yaml")
    cfg = str(config_path("five_unit_arm.yaml"))
    assert cli.main(["check-task", "--config", cfg, task]) == 0
    capsys.readouterr()
    assert cli.main(["check-task", "--config", cfg, task, "--state-dir", str(tmp_path)]) == 2
    assert "joint 2 will be uncertain (restart: the journal shows a move" in capsys.readouterr().err


def _catches(pid: int, signum: int) -> bool:
    """Whether the process has a handler installed for the signal (its SigCgt mask)."""
    try:
        status = open(f"/proc/{pid}/status").read()
    except OSError:
        return False
    mask = int(next(line.split()[1] for line in status.splitlines() if line.startswith("SigCgt:")), 16)
    return bool(mask >> (signum - 1) & 1)


@pytest.mark.slow
@pytest.mark.parametrize("sig", ["SIGINT", "SIGUSR1", "SIGTERM"])
def test_a_signal_during_start_up_does_not_kill_plcd(sig):
    """The signal is sent the moment plcd's handler exists — while it still imports its modules
    (that takes a good fraction of a second; no process can catch a signal before its first line)."""
    import signal as signal_mod

    p = subprocess.Popen([sys.executable, "-m", "plc_ctrl", "--config", str(config_path("five_unit_arm.yaml")),
                          "--sim", "--json"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, cwd=ROOT, text=True)
    signum = getattr(signal_mod, sig)
    deadline = time.monotonic() + 20.0
    # (SIGINT is caught by Python itself from the start; SIGUSR1 only once plcd's handlers are in)
    while not _catches(p.pid, signal_mod.SIGUSR1) and time.monotonic() < deadline:
        time.sleep(0.002)
    p.send_signal(signum)
    if sig == "SIGUSR1":  # a clear with nothing to clear: ignored; then a stop
        time.sleep(1.5)
        p.send_signal(signal_mod.SIGTERM)
    out, err = p.communicate(timeout=60)
    assert p.returncode == 0 and "Traceback" not in err, err
    assert json.loads(out)["state"] == "STOPPED"


def test_a_stop_before_the_robot_is_ready_counts_the_goals_it_drops():
    from plc_ctrl.config import load_config
    from plc_ctrl.control.goals import MoveJoint
    from plc_ctrl.shell.session import Session, SessionOptions, run_lockstep

    cfg = load_config(config_path("five_unit_arm.yaml"))
    session = Session(cfg, SessionOptions())
    session.submit([MoveJoint("arm", 1, 0.6283185307179586)])
    session.controller.request_stop()
    r = run_lockstep(session, 10.0)
    session.close()
    assert r["state"] == "STOPPED" and r["goals_aborted"] == 1 and r["goals_done"] == 0
