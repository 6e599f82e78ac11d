"""The control process's loop: its kernel requests (plcd --rt, --cpu) granted or refused with one
line, the loop carrying on either way; its pacer; its GC policy; the JSON it reports. Behaviour
only: no wall-clock figure is asserted."""

from __future__ import annotations

import errno
import gc
import json
import os
import subprocess
import sys
import time

import pytest

from plc_ctrl.shell import daemon, realtime
from plc_ctrl.config import load_config
from plc_ctrl.shell.realtime import RealtimeRequest
from plc_ctrl.shell.session import Session, SessionOptions
from plc_ctrl.shell import gc_policy
from plc_ctrl.shell.control import RealtimeOptions, run_realtime
from plc_ctrl.shell.gc_policy import GcPolicy
from plc_ctrl.shell.pacing import Pacer

from tests.conftest import ROOT, config_path

LOOP_KEYS = {"period_ms", "ticks", "lateness", "compute", "spin", "overruns", "skipped_ticks", "cpu_percent", "waker",
             "realtime", "gc", "late_by_a_period", "margin_ms", "steal_percent", "steal_cores", "since_ready"}
GRANT_KEYS = {"scheduler", "priority", "cpu", "memory_locked", "gc_frozen", "refused", "gc_collections", "gc_forced"}


def check_loop_report(loop: dict, period_ms: float) -> None:
    assert LOOP_KEYS <= set(loop)
    assert loop["period_ms"] == period_ms and loop["ticks"] > 10
    for part in ("lateness", "compute", "spin"):
        p = loop[part]
        assert set(p) == {"p50_ms", "p99_ms", "max_ms"}
        assert 0.0 <= p["p50_ms"] <= p["p99_ms"] <= p["max_ms"]
    assert loop["overruns"] >= 0 and loop["skipped_ticks"] >= loop["overruns"]
    assert 0.0 < loop["cpu_percent"] <= 100.0 * (os.cpu_count() or 1)  # the process's threads
    assert loop["waker"] in ("timerfd", "sleep")
    assert set(loop["realtime"]) == GRANT_KEYS
    assert loop["gc"]["frozen"] is True and loop["realtime"]["gc_frozen"] is True  # with or without --rt
    since = loop["since_ready"]  # the ticks after the handshake, without start-up's
    assert 0 < since["ticks"] < loop["ticks"] and since["overruns"] <= loop["overruns"]


def run_loop(cfg, rt: RealtimeRequest, duration_s: float = 0.6) -> dict:
    session = Session(cfg, SessionOptions(bus="python-can"))
    try:
        loop = run_realtime(session, RealtimeOptions(duration_s=duration_s, rt=rt))
    finally:
        session.close()
    assert session.controller.state == "STOPPED"
    return loop.report()


@pytest.fixture
def kernel_says_no(monkeypatch):
    """Every request refused, as for an unprivileged user with no rtprio/memlock limits."""
    def refuse(*args):
        raise PermissionError(errno.EPERM, os.strerror(errno.EPERM))

    class NoLock:
        def mlockall(self, flags):
            return -1

    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    monkeypatch.setattr(os, "sched_setaffinity", refuse)
    monkeypatch.setattr(realtime, "_libc", NoLock)
    monkeypatch.setattr(realtime.ctypes, "get_errno", lambda: errno.ENOMEM)


@pytest.mark.slow
def test_every_refused_request_is_one_line_and_the_loop_carries_on(kernel_says_no, capsys):
    cfg = load_config(config_path("five_unit_arm.yaml"))
    gc_was = gc.isenabled()
    loop = run_loop(cfg, RealtimeRequest(rt=True, cpu=0, priority=cfg.realtime.priority))
    err = capsys.readouterr().err.splitlines()
    refused = loop["realtime"]["refused"]
    assert len(refused) == 3 and [f"plcd: {line}" for line in refused] == [e for e in err if e.startswith("plcd:")]
    assert refused[0].startswith("--cpu 0: not pinned (Operation not permitted)")
    assert refused[1].startswith(f"--rt: SCHED_FIFO priority {cfg.realtime.priority} refused (Operation not permitted")
    assert refused[2].startswith("--rt: memory not locked (mlockall: ENOMEM")
    grant = loop["realtime"]
    assert (grant["scheduler"], grant["cpu"], grant["memory_locked"]) == ("SCHED_OTHER", None, False)
    assert grant["gc_frozen"] is True  # the GC needs no permission
    check_loop_report(loop, 4.0)
    assert gc.isenabled() == gc_was and gc.get_freeze_count() == 0  # restored when the loop ended


@pytest.mark.slow
def test_without_rt_the_loop_asks_for_nothing_and_reports_its_timing():
    cfg = load_config(config_path("five_unit_arm.yaml"))
    policy, affinity = os.sched_getscheduler(0), os.sched_getaffinity(0)
    loop = run_loop(cfg, RealtimeRequest())
    grant = {k: v for k, v in loop["realtime"].items() if not k.startswith("gc_")}
    assert grant == {"scheduler": "SCHED_OTHER", "priority": 0, "cpu": None, "memory_locked": False, "refused": []}
    check_loop_report(loop, 4.0)
    assert (os.sched_getscheduler(0), os.sched_getaffinity(0)) == (policy, affinity)


@pytest.mark.slow
def test_plcd_rt_runs_with_what_the_kernel_grants_and_says_what_it_refused(tmp_path):
    """Granted or not (root here, maybe not in CI), plcd --rt --cpu runs and reports it."""
    cpu = min(os.sched_getaffinity(0))
    p = subprocess.run([sys.executable, "-m", "plc_ctrl", "--config", str(config_path("pipe_robot.yaml")), "--sim",
                        "--json", "--duration-s", "0.5", "--rt", "--cpu", str(cpu), "--state-dir", str(tmp_path)],
                       capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert p.returncode == 0, p.stderr
    r = json.loads(p.stdout)
    loop = r["loop"]
    check_loop_report(loop, 2.0)
    grant = loop["realtime"]
    assert [f"plcd: {line}" for line in grant["refused"]] == [e for e in p.stderr.splitlines() if e.startswith("plcd:")]
    assert grant["gc_frozen"] is True
    assert (grant["scheduler"] == "SCHED_FIFO") == (grant["priority"] == 40) == (
        not any("SCHED_FIFO" in line for line in grant["refused"]))
    assert (grant["cpu"] == cpu) == (not any(line.startswith("--cpu") for line in grant["refused"]))
    logged = [json.loads(line) for line in (tmp_path / "events.jsonl").read_text().splitlines()]
    assert [e["message"] for e in logged if e["event"] == "realtime_refused"] == grant["refused"]


@pytest.mark.parametrize("argv, message", [
    (["--sim", "--run", str(ROOT / "config" / "tasks" / "arm_reconfigure.yaml"), "--rt"],
     "plcd: --rt is for the real-time loop; a --sim --run task runs lockstep (add --realtime)\n"),
    (["--sim", "--cpu", "4096"], "plcd: --cpu 4096: not a CPU plcd may run on (allowed: "),
    (["--sim", "--cpu", "-1"], "plcd: --cpu -1: not a CPU plcd may run on (allowed: "),
])
def test_rt_flags_that_cannot_apply_exit_2_with_one_line(argv, message, capsys):
    assert daemon.main(["--config", str(config_path("five_unit_arm.yaml")), *argv]) == 2
    err = capsys.readouterr().err
    assert err.startswith(message) and err.count("\n") == 1


def test_a_config_sets_the_priority_within_bounds(tmp_path):
    from plc_ctrl.config import ConfigError

    text = config_path("five_unit_arm.yaml").read_text()
    assert load_config(config_path("five_unit_arm.yaml")).realtime.priority == 40
    good = tmp_path / "good.yaml"
    good.write_text(text + "realtime: {priority: 70}\n")
    assert load_config(good).realtime.priority == 70
    bad = tmp_path / "bad.yaml"
    bad.write_text(text + "realtime: {priority: 100}\n")
    with pytest.raises(ConfigError, match=r"bad.yaml: realtime.priority: must be in \[1, 99\], got 100"):
        load_config(bad)


def test_the_pacer_never_wakes_before_its_instant_and_spins_at_most_its_margin():
    for use_timerfd in (True, False):
        pacer = Pacer(use_timerfd=use_timerfd)
        try:
            assert pacer.wait_until(time.monotonic() - 1.0) == 0.0  # passed: back at once, nothing spun
            for dt in (0.003, 0.0005, 0.002, 0.0):
                t = time.monotonic() + dt
                spun = pacer.wait_until(t)
                assert time.monotonic() >= t
                assert 0.0 <= spun <= max(dt, pacer.margin_s) + 1e-9
        finally:
            pacer.close()
        assert pacer.kind == ("timerfd" if use_timerfd and sys.platform == "linux" else "sleep")


@pytest.mark.slow
def test_garbage_is_collected_only_with_time_to_spare_unless_it_piles_up():
    policy = GcPolicy()
    was = gc.isenabled()
    policy.start()
    junk = []
    try:
        assert not gc.isenabled() and gc.get_freeze_count() > 0  # start-up's objects frozen
        junk = [[] for _ in range(gc.get_threshold()[0] + 10)]
        policy.in_slack(0.0)
        assert policy.collections == [0, 0, 0]  # due, but no time to spare
        policy.in_slack(0.01)
        assert sum(policy.collections) == 1 and policy.forced == 0 and policy.longest_pause_s > 0
        junk += [[] for _ in range(gc_policy.PILE_UP * gc.get_threshold()[0] + 10)]
        policy.in_slack(0.0)
        assert sum(policy.collections) == 2 and policy.forced == 1  # piled up: the cheapest, anyway
        assert policy.report()["frozen"] is True
    finally:
        del junk
        policy.stop()
    assert gc.isenabled() == was and gc.get_freeze_count() == 0
