"""Scenario files: what happens to the simulated robot, and when.

```yaml
description: a 2 kg bottle in the right finger, and the rear tendon node drops out
seed: 7
duration_s: 4.0   # with --run: keep the robot up at least this long (default: until the task ends)
bus:      # faults on the host's bus (plc_ctrl/io/faultbus.py): drop, delay, duplicate,
          # reorder, corrupt, silence, bus_off. A delay is in seconds (of the sim clock) or in
          # steps: frames through the host's bus, not ticks
  - {kind: silence, node: 1, start_s: 1.0, end_s: 1.2}
plant:    # plant and sensor faults (plc_ctrl/sim/faults.py)
  - {kind: tendon_snap, group: j3, start_s: 2.0}
loads:    # external forces (plc_ctrl/sim/loads.py), world frame, N
  - {chain: right, force_n: [0, 0, -19.6], unit: 0, profile: [[0.5, 0], [1.0, 1], [3.0, 1], [3.5, 0]]}
screws:   # a screw on a joint, resisting its rotation
  - {chain: pipe, joint: 16, run_torque_nmm: 5, seat_after_deg: 360, seat_stiffness_nmm_per_rad: 100}
```
Every key is checked; errors name the file and key path. Names (groups, nodes, chains, joints)
are checked against the robot when the scenario is applied.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from plc_ctrl.config import ConfigError, RobotConfig, _Reader, load_yaml
from plc_ctrl.io.faultbus import Fault as BusFault
from plc_ctrl.io.faultbus import parse_fault

from .faults import PlantFault, parse_plant_fault
from .loads import ExternalLoad, Screw

if TYPE_CHECKING:
    from . import SimRobot


@dataclass(frozen=True)
class Scenario:
    path: str
    description: str
    seed: int
    bus: tuple[BusFault, ...]
    plant: tuple[PlantFault, ...]
    loads: tuple[ExternalLoad, ...]
    screws: tuple[Screw, ...]
    duration_s: float = 0.0  # lockstep keeps the robot running (idle) at least this long


def _vec3(r: _Reader, key: str, default: Any = ...) -> tuple[float, float, float]:
    v = r.sequence(key, default)
    if len(v) != 3 or any(isinstance(x, bool) or not isinstance(x, (int, float)) for x in v):
        r.fail(f"must be three numbers [x, y, z], got {v!r}", key)
    return (float(v[0]), float(v[1]), float(v[2]))


def _read_load(r: _Reader) -> ExternalLoad:
    chain = r.string("chain")
    force = _vec3(r, "force_n")
    unit = r.integer("unit", 0, lo=0, hi=1000)
    offset = _vec3(r, "offset_mm", [0.0, 0.0, 0.0])
    prof_raw = r.sequence("profile", [[0.0, 1.0]])
    profile = []
    for i, pt in enumerate(prof_raw):
        if (not isinstance(pt, list) or len(pt) != 2
                or any(isinstance(x, bool) or not isinstance(x, (int, float)) for x in pt)):
            r.fail(f"must be [t_s, scale], got {pt!r}", f"profile[{i}]")
        if profile and pt[0] <= profile[-1][0]:
            r.fail(f"times must increase, got {pt[0]:g} after {profile[-1][0]:g}", f"profile[{i}]")
        profile.append((float(pt[0]), float(pt[1])))
    if not profile:
        r.fail("must have at least one point", "profile")
    if len(profile) == 1:  # a single point: constant from then on
        profile.append((math.inf, profile[0][1]))
    r.finish()
    return ExternalLoad(chain, force, tuple(profile), unit, offset)


def _read_screw(r: _Reader) -> Screw:
    s = Screw(
        chain=r.string("chain"),
        joint=r.integer("joint", lo=1, hi=1000),
        run_torque_nmm=r.number("run_torque_nmm", 5.0, lo=0),
        seat_after_rad=math.radians(r.number("seat_after_deg", 360.0, lo=0)),
        seat_stiffness_nmm_per_rad=r.number("seat_stiffness_nmm_per_rad", 100.0, lo=0),
    )
    r.finish()
    return s


def parse_scenario(data: Any, path: str = "<scenario>") -> Scenario:
    r = _Reader(path, "", data)
    description = r.string("description", "") if r.has("description") else ""
    seed = r.integer("seed", 0, lo=0, hi=2**63 - 1)
    duration = r.number("duration_s", 0.0, lo=0, hi=3600)
    bus = tuple(parse_fault(r.item("bus", i, f)) for i, f in enumerate(r.sequence("bus", [])))
    plant = tuple(parse_plant_fault(r.item("plant", i, f)) for i, f in enumerate(r.sequence("plant", [])))
    loads = tuple(_read_load(r.item("loads", i, f)) for i, f in enumerate(r.sequence("loads", [])))
    screws = tuple(_read_screw(r.item("screws", i, f)) for i, f in enumerate(r.sequence("screws", [])))
    r.finish()
    return Scenario(path, description, seed, bus, plant, loads, screws, duration)


def load_scenario(path: str | Path) -> Scenario:
    return parse_scenario(load_yaml(path), str(path))


def check_scenario(scenario: Scenario, cfg: RobotConfig) -> None:
    """Refuse names the robot does not have, before anything runs."""
    from . import SimRobot

    sim = SimRobot(cfg)
    apply_to_sim(scenario, sim)


def apply_to_sim(scenario: Scenario, sim: "SimRobot") -> None:
    p = scenario.path
    for i, f in enumerate(scenario.plant):
        sim.inject(f, f"{p}: plant[{i}]")
    for i, ld in enumerate(scenario.loads):
        if ld.chain not in sim.chains:
            raise ConfigError(f"{p}: loads[{i}].chain: no chain {ld.chain!r} (chains: {', '.join(sim.chains)})")
        n = sim.chains[ld.chain].cfg.n_joints
        if ld.unit > n:
            raise ConfigError(f"{p}: loads[{i}].unit: chain {ld.chain!r} has units 1..{n} (0: the tool tip), "
                              f"got {ld.unit}")
        sim.chains[ld.chain].loads.append(ld)
    for i, sc in enumerate(scenario.screws):
        if sc.chain not in sim.chains:
            raise ConfigError(f"{p}: screws[{i}].chain: no chain {sc.chain!r}")
        n = sim.chains[sc.chain].cfg.n_joints
        if sc.joint > n:
            raise ConfigError(f"{p}: screws[{i}].joint: chain {sc.chain!r} has joints 1..{n}, got {sc.joint}")
        sim.chains[sc.chain].screws[sc.joint] = sc
