"""Protocol 1.1 TENSION mode on the simulated tendon nodes, and the perched ring's shorter tendon.

The nodes run OPERATIONAL without a host (``enabled_sim``); setpoints go in as real frames. All
times are simulation times.
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

import firmware_protocol as fp
from firmware_protocol import Decoded, Fault, Mode, NodeState, encode
from plc_ctrl.config import load_config
from plc_ctrl.sim import PlantFault
from plc_ctrl.sim.nodes import TENSION_GAIN_MM_S_PER_N

from tests.conftest import InvariantChecker, config_path, enabled_sim
from tests.firmware.test_c_codec import C_DIR, harness  # noqa: F401  (the compiled C harness fixture)


def _group(cfg, name):
    return next(g for c in cfg.chains for g in c.groups if g.name == name)


class TensionRun:
    """One tendon node of a shipped config, stepped at the config's control rate."""

    def __init__(self, config: str, group: str, start_mm: float | None = None, faults=()):
        self.cfg = load_config(config_path(config))
        self.sim = enabled_sim(self.cfg)
        self.group = _group(self.cfg, group)
        self.node = self.sim.nodes[self.group.node_id]
        if start_mm is not None:
            self.node.position_mm = self.node.target_mm = start_mm
        for f in faults:
            self.sim.inject(f)
        self.k = 0
        self.counter = 0
        self.statuses: list[dict] = []
        self.sim.step(0.0)

    @property
    def now_s(self) -> float:
        return self.k * self.cfg.period_s

    @property
    def max_tension_position_mm(self) -> float:
        g = self.group
        return g.slack_position_mm + g.max_tension_n / g.stiffness_n_per_mm

    def send(self, mode: Mode, position_mm: float, tension_n: float = 0.0) -> None:
        self.counter = (self.counter + 1) & 0xFF
        self.sim.receive([encode("TendonSetpoint", self.group.node_id, position_mm=position_mm, mode=int(mode),
                                 counter=self.counter, tension_n=tension_n)], self.now_s)

    def tension(self, target_n: float, limit_mm: float | None = None) -> None:
        self.send(Mode.TENSION, self.max_tension_position_mm if limit_mm is None else limit_mm, target_n)

    def run(self, seconds: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Step for ``seconds``; per step: time, true tension, actuator position."""
        rows = []
        for _ in range(round(seconds / self.cfg.period_s)):
            self.k += 1
            for f in self.sim.step(self.now_s):
                d = fp.decode(f)
                if d.name == "TendonStatus" and d.node_id == self.group.node_id:
                    self.statuses.append(d.signals)
            rows.append((self.now_s, self.node.tension_n, self.node.position_mm))
        return tuple(np.array(c) for c in zip(*rows))  # type: ignore[return-value]


def settle_time_s(t: np.ndarray, tension: np.ndarray, target_n: float, tol_n: float) -> float:
    """The first time from which the tension stays within tol_n of the target."""
    outside = np.flatnonzero(np.abs(tension - target_n) > tol_n)
    return float(t[0]) if len(outside) == 0 else float(t[outside[-1] + 1])


# (config, group, start position, target, settled within): the shipped tendons, 15-20 N/mm, at
# 250 and 500 Hz; from the locked position (a 10-20 N step) and from slack (0 N)
SETTLING = [
    ("five_unit_arm.yaml", "j1", 4.0, 50.0, 0.1),
    ("five_unit_arm.yaml", "j1", 2.0, 40.0, 0.15),
    ("pipe_robot.yaml", "rear", 9.0, 60.0, 0.15),
    ("pipe_robot.yaml", "rear", 6.0, 45.0, 0.2),
    ("pipe_robot.yaml", "j14", 4.0, 50.0, 0.1),
    ("gripper.yaml", "left_j1", 4.0, 50.0, 0.1),
]


@pytest.mark.parametrize("config, group, start_mm, target_n, within_s", SETTLING,
                         ids=[f"{c.split('.')[0]}-{g}-{s}mm-{t:g}N" for c, g, s, t, _ in SETTLING])
def test_tension_mode_reaches_the_target_in_time_and_holds_it(config, group, start_mm, target_n, within_s):
    r = TensionRun(config, group, start_mm)
    r.tension(target_n)
    t, tension, x = r.run(1.5)
    assert settle_time_s(t, tension, target_n, 0.5) <= within_s
    assert np.all(tension <= target_n + 1e-9)  # approached from below: no overshoot
    assert np.all(np.diff(tension) >= -1e-9)
    assert np.all(np.abs(np.diff(x)) <= r.node.max_speed_mm_s * r.cfg.period_s + 1e-12)  # MAX_SPEED
    held = t >= 0.5
    assert np.all(np.abs(tension[held] - target_n) < 0.01)
    g = r.group
    assert x[-1] == pytest.approx(g.slack_position_mm + target_n / g.stiffness_n_per_mm, abs=1e-6)
    assert r.node.mode == Mode.TENSION and r.node.state == NodeState.OPERATIONAL and r.node.faults == Fault.NONE
    assert r.statuses[-1]["tension_n"] == pytest.approx(target_n, abs=0.01)


def test_the_loop_gain_is_stable_and_monotone_on_every_shipped_tendon():
    for name in ("five_unit_arm.yaml", "gripper.yaml", "pipe_robot.yaml", "bench_single_unit.yaml"):
        cfg = load_config(config_path(name))
        for g in cfg.groups:
            per_step = TENSION_GAIN_MM_S_PER_N * g.stiffness_n_per_mm * cfg.period_s
            assert 0.0 < per_step < 1.0, (name, g.name)  # error shrinks each step, never changes sign
            assert 1.0 / (TENSION_GAIN_MM_S_PER_N * g.stiffness_n_per_mm) <= 0.05  # time constant


@pytest.mark.parametrize("start_mm", [0.0, 4.0])
def test_tension_mode_never_exceeds_max_tension(start_mm):
    r = TensionRun("five_unit_arm.yaml", "j1", start_mm)
    r.tension(60.0, limit_mm=fp.TENDON_TRAVEL_MM[1])  # the target at MAX_TENSION, no position limit in reach
    _, tension, _ = r.run(2.0)
    assert tension.max() <= 60.0
    assert tension[-1] == pytest.approx(60.0, abs=1e-6)
    assert r.node.faults == Fault.NONE and r.node.state == NodeState.OPERATIONAL


def test_tension_mode_stops_at_the_position_limit_when_the_target_is_out_of_reach():
    r = TensionRun("five_unit_arm.yaml", "j1", 4.0)
    r.tension(55.0, limit_mm=4.5)  # 50 N at 4.5 mm
    t, tension, x = r.run(1.0)
    assert x.max() == pytest.approx(4.5, abs=1e-12)
    assert tension[-1] == pytest.approx(50.0, abs=1e-9)
    assert r.node.velocity_mm_s == 0.0 and r.node.mode == Mode.TENSION
    # a limit short of the present position: the node backs off to it
    r.tension(45.0, limit_mm=3.5)
    _, tension, x = r.run(0.5)
    assert x[-1] == pytest.approx(3.5, abs=1e-12) and tension[-1] == pytest.approx(30.0, abs=1e-9)


def test_a_load_cell_reading_low_cannot_pull_past_the_position_limit():
    # 30 N low: the node believes 20 N where there are 50 N, and stops at the limit all the same
    r = TensionRun("five_unit_arm.yaml", "j1", 4.0,
                   faults=[PlantFault("sensor_bias", node=1, signal="tension_n", value=-30.0)])
    r.tension(50.0, limit_mm=4.5)
    _, tension, x = r.run(1.0)
    assert x.max() == pytest.approx(4.5, abs=1e-12) and tension[-1] == pytest.approx(50.0, abs=1e-9)
    assert r.statuses[-1]["tension_n"] == pytest.approx(20.0, abs=0.01)
    assert r.node.faults == Fault.NONE


def test_a_snapped_tendon_in_tension_mode_drives_to_the_limit_and_stops():
    r = TensionRun("five_unit_arm.yaml", "j1", 4.0, faults=[PlantFault("tendon_snap", group="j1")])
    r.tension(40.0, limit_mm=5.0)
    t, tension, x = r.run(0.5)
    assert np.all(tension == 0.0)
    assert x[-1] == 5.0 and x.max() == 5.0
    assert t[np.argmax(x >= 5.0)] == pytest.approx(1.0 / 30.0, abs=r.cfg.period_s)  # at MAX_SPEED 30 mm/s


@pytest.mark.parametrize("bias_n, true_n", [(-10.0, 50.0), (10.0, 30.0)])
def test_a_biased_load_cell_makes_the_node_settle_at_the_wrong_true_tension(bias_n, true_n):
    """Documented behaviour: the node regulates what its load cell reads; the host must catch a
    lying sensor by other means (position against slack + T/k)."""
    r = TensionRun("five_unit_arm.yaml", "j2", 4.0,
                   faults=[PlantFault("sensor_bias", node=2, signal="tension_n", value=bias_n)])
    r.tension(40.0)
    _, tension, x = r.run(1.0)
    assert tension[-1] == pytest.approx(true_n, abs=1e-6)
    assert x[-1] == pytest.approx(2.0 + true_n / 20.0, abs=1e-6)
    assert r.statuses[-1]["tension_n"] == pytest.approx(40.0, abs=0.01)  # it reports the target, reached


def test_a_tension_spike_fools_the_loop_for_one_step():
    r = TensionRun("five_unit_arm.yaml", "j1", 4.0)
    r.tension(40.0)
    r.run(0.2)
    dt = r.cfg.period_s
    r.sim.inject(PlantFault("sensor_spike", start_s=r.now_s + dt / 2, node=1, signal="tension_n", value=-40.0))
    _, tension, _ = r.run(0.3)
    # one step on 40 N of false error: 80 mm/s wanted, MAX_SPEED 30 mm/s allowed, at k = 20 N/mm
    speed = min(TENSION_GAIN_MM_S_PER_N * 40.0, r.node.max_speed_mm_s)
    assert speed == 30.0
    assert tension.max() == pytest.approx(40.0 + speed * dt * 20.0, abs=1e-6)  # 42.4 N
    assert tension[-1] == pytest.approx(40.0, abs=0.01)


def test_tension_setpoints_above_max_tension_are_bad_setpoints():
    r = TensionRun("five_unit_arm.yaml", "j1", 4.0)
    r.tension(60.0)  # at MAX_TENSION: fine
    assert r.node.state == NodeState.OPERATIONAL and r.node.tension_target_n == 60.0
    r.tension(60.01)
    assert r.node.state == NodeState.FAULT and r.node.faults == Fault.BAD_SETPOINT
    x = r.node.position_mm
    r.run(0.2)
    assert r.node.position_mm == x and r.node.mode == Mode.HOLD  # latched and holding


def test_tension_n_is_ignored_outside_tension_mode():
    r = TensionRun("five_unit_arm.yaml", "j1", 4.0)
    r.send(Mode.POSITION, 4.5, tension_n=655.35)
    _, tension, x = r.run(0.5)
    assert r.node.faults == Fault.NONE and r.node.mode == Mode.POSITION
    assert x[-1] == 4.5 and tension[-1] == pytest.approx(50.0)


def test_a_non_finite_tension_target_is_a_bad_setpoint():
    # a CAN frame cannot carry one; the node checks what its decoder hands it all the same
    r = TensionRun("five_unit_arm.yaml", "j1", 4.0)
    bad = Decoded("TendonSetpoint", 1, {"position_mm": 5.0, "mode": 2, "counter": 9, "tension_n": math.nan})
    r.node.on_frame(bad, r.now_s)
    assert r.node.faults == Fault.BAD_SETPOINT


def test_tension_mode_on_a_shaft_node_is_a_bad_setpoint():
    cfg = load_config(config_path("five_unit_arm.yaml"))
    sim = enabled_sim(cfg)
    shaft = sim.nodes[cfg.chains[0].shaft.node_id]
    sim.receive([encode("ShaftSetpoint", shaft.node_id, angle_rad=0.0, mode=int(Mode.TENSION), counter=1,
                        torque_limit_nmm=0)], 0.01)
    assert shaft.state == NodeState.FAULT and shaft.faults == Fault.BAD_SETPOINT


@pytest.mark.parametrize("how", ["hold_setpoint", "estop", "disable"])
def test_a_hold_freezes_the_actuator_and_leaves_tension_mode(how):
    r = TensionRun("five_unit_arm.yaml", "j1", 4.0)
    r.tension(60.0)
    r.run(0.02)  # mid-way up
    x = r.node.position_mm
    assert 4.0 < x < 4.9 and r.node.mode == Mode.TENSION
    if how == "hold_setpoint":
        r.send(Mode.HOLD, 4.0)
    elif how == "estop":
        r.sim.receive([encode("EStop", 0, reason=1)], r.now_s)
    else:
        r.sim.receive([encode("NodeCommand", 1, command=int(fp.Command.DISABLE))], r.now_s)
    _, tension, xs = r.run(0.5)
    assert r.node.mode == Mode.HOLD and r.node.tension_target_n == 0.0
    assert np.all(xs == x) and tension[-1] == pytest.approx(20.0 * (x - 2.0))


def test_tension_setpoints_feed_the_watchdog_and_repeats_do_not():
    r = TensionRun("five_unit_arm.yaml", "j1", 4.0)
    r.node.watchdog_s = 0.1
    for _ in range(10):  # a fresh TENSION setpoint every 50 ms for 0.5 s
        r.tension(45.0)
        r.run(0.05)
    assert r.node.state == NodeState.OPERATIONAL and r.node.tension_n == pytest.approx(45.0, abs=1e-6)
    repeat = encode("TendonSetpoint", 1, position_mm=5.0, mode=2, counter=r.counter, tension_n=45.0)
    for _ in range(4):  # the same frame again and again: not fresh
        r.sim.receive([repeat], r.now_s)
        r.run(0.05)
    assert r.node.faults == Fault.WATCHDOG and r.node.mode == Mode.HOLD


# ---------------------------------------------------------------------------------------------
# the perched ring shortens the tendon path


def _perch_joint_3(r: TensionRun) -> None:
    """Release joint 3, turn the shaft half a tooth (plus the friction lag), so that relocking
    puts its ring tooth tip on tooth tip."""
    chain = r.sim.chains["arm"]
    r.send(Mode.POSITION, 0.0)
    r.run(0.4)
    sc = r.cfg.chain(None).shaft
    chain.shaft.target_rad = chain.shaft.angle_rad + math.radians(18) + sc.friction_nmm / sc.torsional_stiffness_nmm_per_rad
    r.run(1.2)
    assert math.degrees(chain.q_rad[2]) == pytest.approx(18.0)


def _mesh_joint_3(r: TensionRun) -> tuple[np.ndarray, np.ndarray]:
    """Turn the perched joint back 4° into its capture window; returns (tension, position) per step."""
    chain = r.sim.chains["arm"]
    chain.shaft.target_rad = chain.shaft.angle_rad - math.radians(4)
    _, tension, x = r.run(0.5)
    assert not chain.perched.any() and chain.engaged.all()
    assert chain.q_rad[2] == pytest.approx(0.0, abs=1e-12)
    return tension, x


def test_a_perched_ring_stops_the_actuator_short_by_a_tooth_height_in_tension_mode():
    r = TensionRun("five_unit_arm.yaml", "j3")
    chain = r.sim.chains["arm"]
    _perch_joint_3(r)
    r.tension(30.0)
    _, tension, x = r.run(0.5)
    assert chain.perched.tolist() == [False, False, True, False, False] and not chain.engaged[2]
    assert chain.effective_slack_mm().tolist() == [2.0, 2.0, 1.0, 2.0, 2.0]
    assert tension[-1] == pytest.approx(30.0, abs=1e-6)
    assert x[-1] == pytest.approx(2.0 - 1.0 + 30.0 / 20.0, abs=1e-6)  # 2.5 mm, not 3.5 mm
    tension, x = _mesh_joint_3(r)
    meshed_at = np.argmax(tension < 20.0)
    # lost k·h at once — less the little the shaft's twist that turned it in lifts the ring up its
    # flanks (tooth-flank model: ~0.1 mm, dropping back as the twist relaxes)
    assert 30.0 - 20.0 * 1.0 <= tension[meshed_at] < 30.0 - 20.0 * 0.8
    assert x[-1] == pytest.approx(3.5, abs=1e-6) and tension[-1] == pytest.approx(30.0, abs=1e-6)  # pulled in by h
    assert chain.effective_slack_mm().tolist() == [2.0] * 5


def test_a_perched_ring_in_position_hold_reads_k_h_more_until_it_meshes():
    r = TensionRun("five_unit_arm.yaml", "j3")
    chain = r.sim.chains["arm"]
    _perch_joint_3(r)
    r.send(Mode.POSITION, 3.5)
    _, tension, x = r.run(0.5)
    assert chain.perched[2] and x[-1] == 3.5
    assert tension[-1] == pytest.approx(20.0 * (3.5 - 1.0))  # 50 N where a meshed ring reads 30 N
    tension, x = _mesh_joint_3(r)
    assert np.all(x == 3.5)
    assert tension[-1] == pytest.approx(30.0)


def test_every_perched_joint_of_a_multi_joint_group_shortens_its_slack():
    cfg = load_config(config_path("pipe_robot.yaml"))
    sim = enabled_sim(cfg)
    chain = sim.chains["pipe"]
    chain.perched[[0, 4, 14]] = True  # rear joints 1 and 5, and joint 15 (group j15)
    assert chain.effective_slack_mm().tolist() == [6.0 - 2.0, 2.0, 1.0, 2.0]
    chain.tendons["rear"].position_mm = 7.0
    assert chain.group_tensions_n()[0] == pytest.approx(15.0 * (7.0 - 4.0))


# ---------------------------------------------------------------------------------------------
# codec, C, and the test invariant


@pytest.mark.slow
def test_tension_setpoint_round_trips_in_python_and_c(harness):  # noqa: F811
    values = {"position_mm": 5.125, "mode": 2, "counter": 200, "tension_n": 42.42}
    f = encode("TendonSetpoint", 3, **values)
    assert len(f.data) == 8 and f.data[6:8] == (4242).to_bytes(2, "little")
    assert fp.decode(f).signals == pytest.approx(values)
    order = ["position_mm", "mode", "counter", "tension_n"]
    (enc,) = harness(["E TendonSetpoint " + " ".join(repr(float(values[s])) for s in order)])
    assert enc == f"OK {f.data.hex()}"
    (dec,) = harness([f"D TendonSetpoint {f.data.hex()}"])
    assert dec == "OK 5125 2 200 4242 | 5.125 2 200 42.420000000000002"
    header = (C_DIR / "plc.h").read_text()
    assert "#define PLC_TENDON_SETPOINT_LENGTH (8u)" in header
    assert "#define PLC_TENDON_SETPOINT_MODE_TENSION_CHOICE (2u)" in header
    assert "#define PLC_PROTOCOL_VERSION_MINOR 2u" in (C_DIR / "plc_protocol_ids.h").read_text()


def test_invariant_checker_holds_tension_setpoints_to_the_group_limits():
    cfg = load_config(config_path("five_unit_arm.yaml"))
    checker = InvariantChecker(cfg)
    session = SimpleNamespace(sim=SimpleNamespace(last_steps=[], chains={}), controller=SimpleNamespace(joints={}))

    def check(position_mm, tension_n):
        checker(session, 0.0, [encode("TendonSetpoint", 1, position_mm=position_mm, mode=2, counter=1,
                                      tension_n=tension_n)])

    check(5.0, 60.0)  # at the limits: slack 2 + 60 N / 20 N/mm
    assert checker.max_commanded_tension_n == 60.0 and checker.tendon_setpoints == 1
    with pytest.raises(AssertionError, match="j1 commanded 60.01 N"):
        check(5.0, 60.01)
    with pytest.raises(AssertionError, match="j1 TENSION limit 5.001 mm > 5.0 mm"):
        check(5.001, 40.0)
