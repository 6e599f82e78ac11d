"""The plant's quiet-step fast path leaves the simulator exactly as the full step does."""

from __future__ import annotations

import math

import numpy as np
import pytest

from plc_ctrl.config import load_config
from plc_ctrl.control.goals import MoveJoint, SetStiffness, Wait
from plc_ctrl.shell.session import Session, SessionOptions, run_lockstep
from plc_ctrl.sim.faults import PlantFault
from plc_ctrl.sim.plant import SimChain
from plc_ctrl.sim.scenario import load_scenario

from tests.conftest import ROOT, config_path

R = math.radians


def snapshot(sim) -> list:
    """Everything a step can change, exactly (floats by value and sign)."""
    out = []
    for ch in sim.chains.values():
        out.append((ch.q_rad.tobytes(), ch.engaged.tobytes(), ch.perched.tobytes(), repr(ch.twist_rad),
                    ch._rise_n.tobytes(), len(ch.slip_events), len(ch.perch_events), len(ch.ambiguous_events)))
    for node_id in sorted(sim.nodes):
        n = sim.nodes[node_id]
        out.append((node_id, repr(sorted((k, repr(v)) for k, v in vars(n).items()
                                         if isinstance(v, (int, float, bool, str)) or k in ("state", "mode")))))
    return out


def run(cfg, goals, fast, *, scenario=None, faults=()):
    steps, frames, quiet = [], [], [0]
    if not fast:
        orig = SimChain._quiet_step
        SimChain._quiet_step = lambda self, dt_s: None
    try:
        session = Session(cfg, SessionOptions(scenario=scenario))
        for f in faults:
            session.sim.inject(f)
        if fast:
            for ch in session.sim.chains.values():
                inner = ch._quiet_step
                ch._quiet_step = lambda dt_s, _inner=inner: (r := _inner(dt_s)) is not None and quiet.__setitem__(
                    0, quiet[0] + 1) or r
        session.hooks.append(lambda s, t, out: (steps.append(snapshot(s.sim)),
                                                frames.append([(f.can_id, f.data) for f in out])))
        session.submit(goals)
        r = run_lockstep(session, 60.0)
        session.close()
    finally:
        if not fast:
            SimChain._quiet_step = orig
    return steps, frames, r, quiet[0]


@pytest.mark.slow
@pytest.mark.parametrize("config, goals, scenario, faults", [
    ("gripper.yaml", [MoveJoint("left", 1, R(72)), Wait(0.5), MoveJoint("right", 3, R(-36))], None, ()),
    ("five_unit_arm.yaml", [MoveJoint("arm", 2, R(36)), SetStiffness("arm", ("j1", "j2"), 20.0), SetStiffness("arm", ("j4",), "slack"), Wait(0.3)], None,
     (PlantFault("stuck_actuator", start_s=2.0, end_s=2.3, node=3),
      PlantFault("sensor_bias", start_s=0.5, node=1, signal="tension_n", value=2.0))),
    ("gripper.yaml", [Wait(1.0)], "gripper_bottle.yaml", ()),
    ("pipe_robot.yaml", [MoveJoint("pipe", 16, R(36))], "pipe_screw.yaml", ()),
])
def test_a_quiet_step_is_the_full_step(config, goals, scenario, faults):
    cfg = load_config(config_path(config))
    sc = load_scenario(ROOT / "config" / "scenarios" / scenario) if scenario else None
    fast_steps, fast_frames, rf, quiet = run(cfg, goals, True, scenario=sc, faults=faults)
    full_steps, full_frames, rs, _ = run(cfg, goals, False, scenario=sc, faults=faults)
    if sc is not None and sc.loads:
        assert quiet == 0  # a chain under a load is never quiet
    else:
        assert quiet > 50  # the fast path really ran
    assert len(fast_steps) == len(full_steps)
    for k, (a, b) in enumerate(zip(fast_steps, full_steps)):
        assert a == b, f"tick {k}"
    assert fast_frames == full_frames
    assert (rf["state"], rf["q_deg_true"]) == (rs["state"], rs["q_deg_true"])


def test_a_snapped_tendon_or_a_moved_actuator_ends_the_quiet_steps():
    cfg = load_config(config_path("five_unit_arm.yaml"))
    session = Session(cfg, SessionOptions())
    session.submit([Wait(1.0)])
    c, k = session.controller, 0
    while c.state != "EXECUTING_WAIT":
        session.tick(k * cfg.period_s)
        k += 1
    for _ in range(20):
        session.tick(k * cfg.period_s)
        k += 1
    chain = session.sim.chains["arm"]
    assert chain._quiet_step(cfg.period_s) is not None
    chain.snapped[1] = True
    assert chain._quiet_step(cfg.period_s) is None
    chain.snapped[1] = False
    assert chain._quiet_step(cfg.period_s) is not None
    chain.tendons["j3"].target_mm += 0.5
    assert chain._quiet_step(cfg.period_s) is None
    session.close()
    assert np.all(chain.engaged)
