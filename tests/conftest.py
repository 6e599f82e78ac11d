from __future__ import annotations

import math
from pathlib import Path

import pytest

from firmware_protocol import Mode, ProtocolError, decode
from plc_ctrl.config import RobotConfig, load_config
from plc_ctrl.runtime import Session, SessionOptions, run_lockstep

ROOT = Path(__file__).resolve().parents[1]
CONFIG_DIR = ROOT / "config"
SHIPPED_CONFIGS = sorted(p.name for p in CONFIG_DIR.glob("*.yaml"))


def config_path(name: str) -> Path:
    return CONFIG_DIR / name


class InvariantChecker:
    """The safety invariants (docs/architecture.md), asserted on every tick of a lockstep run (a tick hook)."""

    def __init__(self, cfg: RobotConfig):
        self.cfg = cfg
        self.ticks = 0
        self.shaft_moves = 0
        self.tendon_setpoints = 0
        self.max_commanded_tension_n = 0.0
        self.known_checks = 0
        self._groups = {g.node_id: g for g in cfg.groups}
        self._last_shaft: dict[int, float] = {}
        self._last_free_s: dict[str, float] = {}

    def __call__(self, session: Session, now_s: float, frames_out) -> None:
        self.ticks += 1
        sim = session.sim
        # 1. a chain's shaft turns only while exactly one of its joints is free: checked on what the
        # host commands (a load can back-drive the motor, a ring camming onto a tooth can wind the
        # shaft: that is the plant's doing). A POSITION setpoint that moves the shaft needs the
        # plant to have exactly one free joint on that chain, of a single-joint group.
        free = {st.chain: st.free_joints for st in sim.last_steps}
        for name, joints in free.items():
            if joints:
                self._last_free_s[name] = now_s
        shafts = {c.shaft.node_id: c for c in self.cfg.chains}
        c = session.controller
        for f in frames_out:
            try:
                m = decode(f)
            except ProtocolError:
                continue
            if m.name != "ShaftSetpoint" or m.node_id not in shafts:
                continue
            angle, last = m.signals["angle_rad"], self._last_shaft.get(m.node_id)
            self._last_shaft[m.node_id] = angle
            if m.signals["mode"] not in (Mode.POSITION, Mode.TORQUE_LIMITED) or last is None or abs(angle - last) < 1e-9:
                continue
            chain = shafts[m.node_id]
            self.shaft_moves += 1
            if not free[chain.name] and c.locking.seating(chain.name):
                # a ring being seated drops into its gap between two status samples: the host stops
                # the (slowed) shaft once it sees it, within the detection latency
                latency_s = 2.0 / self.cfg.bus.status_rate_hz + 3.0 * self.cfg.period_s
                assert now_s - self._last_free_s.get(chain.name, -1.0) <= latency_s + 1e-9, (
                    f"t={now_s}: chain {chain.name} seat turn went on long after its ring meshed")
                continue
            assert len(free[chain.name]) == 1, f"t={now_s}: chain {chain.name} shaft commanded with free {free[chain.name]}"
            assert not chain.group_of_joint(free[chain.name][0]).is_multi_joint
        # 2. no commanded tension beyond the configured maximum
        for f in frames_out:
            try:
                m = decode(f)
            except ProtocolError:
                continue
            if m.name == "TendonSetpoint":
                g = self._groups[m.node_id]
                position = m.signals["position_mm"]
                if m.signals["mode"] == Mode.TENSION:  # a tension target, and a limit no further than max tension
                    tension = m.signals["tension_n"]
                    limit = g.slack_position_mm + g.max_tension_n / g.stiffness_n_per_mm
                    assert position <= limit + 1e-6, f"t={now_s}: {g.name} TENSION limit {position} mm > {limit} mm"
                else:
                    tension = max(0.0, g.stiffness_n_per_mm * (position - g.slack_position_mm))
                self.tendon_setpoints += 1
                self.max_commanded_tension_n = max(self.max_commanded_tension_n, tension)
                assert tension <= g.max_tension_n + 1e-6, f"t={now_s}: {g.name} commanded {tension} N"
        # 3. the estimate of a locked joint is a tooth index
        c = session.controller
        for (chain, j), jm in c.joints.items():
            if jm.state == "LOCKED":
                step = session.cfg.chain(chain).tooth_rad
                k = c.q_rad[chain][j - 1] / step
                assert abs(k - round(k)) < 1e-9, f"t={now_s}: locked {chain} joint {j} estimate off tooth"
        # 8. a joint not listed as uncertain equals the robot's angle: checked for every locked,
        # known joint whose ring the simulator has meshed (a ring lifted right now is in flux; the
        # host sees it two status samples later, and it is compared again once it reseats)
        for name, chain_sim in sim.chains.items():
            for j in range(1, chain_sim.cfg.n_joints + 1):
                jm = c.joints[(name, j)]
                if jm.state != "LOCKED" or not c.estimate.known(name, j) or not chain_sim.engaged[j - 1]:
                    continue
                if (name, j) in c.estimate.in_motion:
                    continue
                d = (c.q_rad[name][j - 1] - chain_sim.q_rad[j - 1] + math.pi) % (2 * math.pi) - math.pi
                self.known_checks += 1
                # a ring the shaft's torque holds up its flanks is off its tooth centre but on its
                # tooth (elastic: it drops back when the torque goes); its tooth is what is claimed
                half = 0.5 * session.cfg.chain(name).tooth_rad
                on_flank = chain_sim.flank_lift_mm[j - 1] > 0.0 and abs(d) < half
                assert on_flank or abs(d) < 1e-6, (f"t={now_s}: {name} joint {j} known at "
                                       f"{math.degrees(c.q_rad[name][j - 1]):.3f}°, robot at "
                                       f"{math.degrees(chain_sim.q_rad[j - 1]):.3f}°")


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
            [sys.executable, "-m", "plc_ctrl.daemon", "--sim", "--json", "--state-dir", str(state_dir), *args],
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
