from __future__ import annotations

from pathlib import Path

import pytest

from plc_ctrl.config import RobotConfig, load_config
from plc_ctrl.shell.session import Session, SessionOptions, run_lockstep
from plc_ctrl.sim.invariants import InvariantChecker  # noqa: F401  (the tests take it from here)

ROOT = Path(__file__).resolve().parents[1]
CONFIG_DIR = ROOT / "config"
SHIPPED_CONFIGS = sorted(p.name for p in CONFIG_DIR.glob("*.yaml"))


def config_path(name: str) -> Path:
    return CONFIG_DIR / name


def load_tool(name: str):
    """A script of tools/ as a module (they are not a package): ``load_tool("fuzz")``."""
    import importlib.util
    import sys

    spec = importlib.util.spec_from_file_location(f"plc_tools_{name}", ROOT / "tools" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


def lockstep(cfg: RobotConfig, goals, *, check=True, hooks=(), max_sim_s=120.0, **opts):
    session = Session(cfg, SessionOptions(**opts))
    checker = InvariantChecker(cfg)
    if check:
        session.hooks.append(checker)
    session.hooks.extend(hooks)
    session.submit(list(goals))
    try:
        result = run_lockstep(session, max_sim_s)
    finally:
        session.close()
    return result, session, checker


def wrap_deg(a: float) -> float:
    return a % 360.0


def assert_angles_equal(got, want, tol_deg=1e-6):
    assert len(got) == len(want)
    for g, w in zip(got, want):
        d = abs((g - w + 180.0) % 360.0 - 180.0)
        assert d <= tol_deg, f"{got} != {want}"


@pytest.fixture(params=SHIPPED_CONFIGS)
def shipped_config(request) -> RobotConfig:
    return load_config(config_path(request.param))


def enabled_sim(cfg: RobotConfig):
    """A SimRobot whose nodes are OPERATIONAL with no host (their watchdogs out of the way)."""
    from firmware_protocol import NodeState
    from plc_ctrl.sim import SimRobot

    sim = SimRobot(cfg)
    for node in sim.nodes.values():
        node.state = NodeState.OPERATIONAL
        node._last_setpoint_s = 0.0
        node.watchdog_s = 1e9
    return sim


class RealtimeDaemon:
    """plcd in real time as a subprocess, with its event log in a state dir, for signal tests."""

    def __init__(self, state_dir: Path, *args: str):
        import os
        import subprocess
        import sys

        self.log = state_dir / "events.jsonl"
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "plc_ctrl.shell.daemon", "--sim", "--json", "--state-dir", str(state_dir), *args],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, cwd=ROOT, text=True,
            env=dict(os.environ, PYTHONUNBUFFERED="1"))

    def log_count(self, text: str) -> int:
        return self.log.read_text().count(text) if self.log.exists() else 0

    def wait_for(self, text: str, count: int = 1, timeout_s: float = 30.0) -> None:
        import time

        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.log_count(text) >= count:
                return
            if self.proc.poll() is not None:
                pytest.fail(f"plcd exited ({self.proc.returncode}) before {text!r}: {self.proc.stderr.read()}")
            time.sleep(0.05)
        pytest.fail(f"plcd never logged {text!r} {count}×")

    def signal(self, sig) -> None:
        assert self.proc.poll() is None, "plcd exited on its own"
        self.proc.send_signal(sig)

    def finish(self, timeout_s: float = 30.0) -> dict:
        """Wait for exit; assert exit code 0; the --json result."""
        import json

        try:
            out, err = self.proc.communicate(timeout=timeout_s)
        finally:
            if self.proc.poll() is None:
                self.proc.kill()
        assert self.proc.returncode == 0, err
        return json.loads(out)


# Test files that start a real-time plcd (its watchdogs trip at 100 ms): under pytest-xdist
# (--dist loadgroup) they share one worker, so two real-time daemons never starve each other on
# a two-core machine; the other worker runs the rest beside them. (Two groups, two daemons at once,
# were 20 s faster and once let a --sim-process run fall behind: robustness first.)
REALTIME_FILES = {"tests/commands/test_one_line_commands.py", "tests/control/test_latches_and_limits.py",
                  "tests/io/test_unixbus.py", "tests/shell/test_api.py", "tests/shell/test_daemon_keeps_its_robot.py",
                  "tests/shell/test_foxglove_view.py", "tests/shell/test_plcd_options.py",
                  "tests/shell/test_service.py", "tests/shell/test_realtime.py", "tests/tasks/test_end_to_end.py",
                  "tests/tasks/test_estimate_honesty.py"}


def pytest_collection_modifyitems(config, items):
    for item in items:
        if Path(item.fspath).resolve().relative_to(ROOT).as_posix() in REALTIME_FILES:
            item.add_marker(pytest.mark.xdist_group("realtime"))
