"""Scenario files: what happens to the simulated robot, and when.

```yaml
description: a 2 kg bottle in the right finger, and the rear tendon node drops out
seed: 7
duration_s: 4.0   # with --run: keep the robot up at least this long (default: until the task ends)
bus:      # faults on the host's bus (plc_ctrl/sim/faultbus.py): drop, delay, duplicate,
          # reorder, corrupt, silence, bus_off. A delay is in seconds (of the sim clock) or in
          # steps: frames through the host's bus, not ticks
  - {kind: silence, node: 1, start_s: 1.0, end_s: 1.2}
plant:    # plant and sensor faults (plc_ctrl/sim/faults.py)
  - {kind: tendon_snap, group: j3, start_s: 2.0}
loads:    # external forces (plc_ctrl/sim/loads.py), world frame, N
  - {chain: right, force_n: [0, 0, -19.6], unit: 0, profile: [[0.5, 0], [1.0, 1], [3.0, 1], [3.5, 0]]}
screws:   # a screw on a joint, resisting its rotation
  - {chain: pipe, joint: 16, run_torque_nmm: 5, seat_after_deg: 360, seat_stiffness_nmm_per_rad: 100,
     thread: right}   # right: a positive turn of the joint drives it in (tightens); left: a negative one
objects:  # compliant objects the chains press into (plc_ctrl/sim/loads.py Sponge), robot frame
  - {kind: sponge, center_mm: [0, 8, 57], radius_mm: 20, stiffness_n_per_mm: 1.0,
     chains: [left, right], start_s: 1.0}   # chains: default all; present from start_s until end_s
  - {kind: sponge, path: [[2.0, 0, 14, 57], [3.0, 0, 8, 57]], radius_mm: 20, stiffness_n_per_mm: 1.0}
    # path instead of center_mm: [t_s, x, y, z] points, the centre moving linearly between them
pipe:     # a pipe around a chain (plc_ctrl/sim/pipe.py), robot frame; the base is pushed in along
          # its first segment by feed: [[t_s, mm], …] (piecewise linear)
  {chain: pipe, centerline_mm: [[7.7, 0, 300], [7.7, 0, 500], [7.7, 6.0, 568.4], [7.7, 24.1, 618.9]],
   radius_mm: 10, wall_stiffness_n_per_mm: 1, feed: [[1.5, 0], [7.5, 300]]}
```
Every key is checked; errors name the file and key path. Names (groups, nodes, chains, joints,
and the nodes and frame ids bus faults name) are checked against the robot by ``check_scenario``
(plcd does so before anything runs) and again when the scenario is applied.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import firmware_protocol as fp
from firmware_protocol import ProtocolError
from plc_ctrl.config import RobotConfig
from plc_ctrl.sim.faultbus import Fault as BusFault
from plc_ctrl.sim.faultbus import parse_fault
from plc_ctrl.reader import ConfigError, Reader, describe, load_yaml, short_repr

from .faults import PlantFault, parse_plant_fault
from .loads import ExternalLoad, Screw, Sponge
from .pipe import Pipe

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
    # (key path, node id) of every node a bus fault names, by ``node`` or inside an ``id``
    bus_nodes: tuple[tuple[str, int], ...] = ()
    objects: tuple[Sponge, ...] = ()  # compliant objects the chains press into
    pipe: Pipe | None = None  # a pipe around a chain, its base fed in


MAX_TIME_S = 1e6  # profile times
MAX_FORCE_N = 1e4  # per component: a tonne-force, far beyond any PLC robot's load
MAX_OFFSET_MM = 1e4
MAX_SCALE = 1e3  # of a load profile
MAX_TORQUE_NMM = 1e6
MAX_SEAT_DEG = 36_000.0  # a hundred turns
MAX_SEAT_STIFFNESS_NMM_PER_RAD = 1e9
MAX_OBJECT_MM = 1e4
MAX_OBJECT_STIFFNESS_N_PER_MM = 1e4
OBJECT_KINDS = ("sponge",)


def _read_time_series(r: Reader, key: str, default: list, value: str, bound: float) -> list[tuple[float, float]]:
    """``key: [[t_s, value], …]``: times from 0 and increasing, values within ±bound, one point at least."""
    series: list[tuple[float, float]] = []
    for i, pt in enumerate(r.sequence(key, default)):
        where = f"{key}[{i}]"
        if not isinstance(pt, list) or len(pt) != 2:
            r.fail(f"must be [t_s, {value}], got {describe(pt)}", where)
        t = r.check_number(pt[0], f"{where}[0]", lo=0, hi=MAX_TIME_S)
        v = r.check_number(pt[1], f"{where}[1]", lo=-bound, hi=bound)
        if series and t <= series[-1][0]:
            r.fail(f"times must increase, got {t:g} after {series[-1][0]:g}", where)
        series.append((t, v))
    if not series:
        r.fail("must have at least one point", key)
    return series


def _read_load(r: Reader) -> ExternalLoad:
    chain = r.string("chain")
    force = r.vec3("force_n", bound=MAX_FORCE_N)
    unit = r.integer("unit", 0, lo=0, hi=1000)
    offset = r.vec3("offset_mm", [0.0, 0.0, 0.0], bound=MAX_OFFSET_MM)
    profile = _read_time_series(r, "profile", [[0.0, 1.0]], "scale", MAX_SCALE)
    if len(profile) == 1:  # a single point: constant from then on
        profile.append((math.inf, profile[0][1]))
    r.finish()
    return ExternalLoad(chain, force, tuple(profile), unit, offset)


def _read_screw(r: Reader) -> Screw:
    s = Screw(
        chain=r.string("chain"),
        joint=r.integer("joint", lo=1, hi=1000),
        run_torque_nmm=r.number("run_torque_nmm", 5.0, lo=0, hi=MAX_TORQUE_NMM),
        seat_after_rad=math.radians(r.number("seat_after_deg", 360.0, lo=0, hi=MAX_SEAT_DEG)),
        seat_stiffness_nmm_per_rad=r.number("seat_stiffness_nmm_per_rad", 100.0, lo=0,
                                            hi=MAX_SEAT_STIFFNESS_NMM_PER_RAD),
        tighten=1 if r.choice("thread", ("right", "left"), "right", what="thread") == "right" else -1,
    )
    r.finish()
    return s


MAX_PIPE_MM = 1e5  # centreline coordinates and feed: 100 m


def _read_pipe(r: Reader) -> Pipe:
    chain = r.string("chain")
    points = r.sequence("centerline_mm")
    if len(points) < 2:
        r.fail(f"needs at least two points [x, y, z], got {len(points)}", "centerline_mm")
    line = []
    for i, pt in enumerate(points):
        key = f"centerline_mm[{i}]"
        if not isinstance(pt, list) or len(pt) != 3:
            r.fail(f"must be [x, y, z] mm, got {describe(pt)}", key)
        xyz = tuple(r.check_number(v, f"{key}[{k}]", lo=-MAX_PIPE_MM, hi=MAX_PIPE_MM) for k, v in enumerate(pt))
        if line and math.dist(xyz, line[-1]) < 1e-6:
            r.fail("repeats the point before it (a segment needs a length)", key)
        line.append(xyz)
    radius = r.number("radius_mm", lo=0, lo_open=True, hi=1000)
    wall = r.number("wall_stiffness_n_per_mm", 5.0, lo=0, lo_open=True, hi=1e4)
    feed = _read_time_series(r, "feed", [[0.0, 0.0]], "mm", MAX_PIPE_MM)
    r.finish()
    return Pipe(chain, tuple(line), radius, wall, tuple(feed))


def _read_object(r: Reader) -> Sponge:
    r.choice("kind", OBJECT_KINDS, what="object kind")
    chains = r.sequence("chains", [])
    for i, name in enumerate(chains):
        if not isinstance(name, str) or not name:
            r.fail(f"must be a chain name, got {describe(name)}", f"chains[{i}]")
    start = r.number("start_s", 0.0, lo=0, hi=MAX_TIME_S)
    end = r.number("end_s", math.inf, lo=0, hi=MAX_TIME_S) if r.has("end_s") else math.inf
    r.used.add("end_s")
    if end <= start:
        r.fail(f"must be after start_s ({start:g} s), got {end:g}", "end_s")
    o = Sponge(path=_read_object_path(r),
               radius_mm=r.number("radius_mm", lo=0, lo_open=True, hi=MAX_OBJECT_MM),
               stiffness_n_per_mm=r.number("stiffness_n_per_mm", lo=0, lo_open=True,
                                           hi=MAX_OBJECT_STIFFNESS_N_PER_MM),
               chains=tuple(dict.fromkeys(chains)), start_s=start, end_s=end)
    r.finish()
    return o


def _read_object_path(r: Reader) -> tuple[tuple[float, float, float, float], ...]:
    """``center_mm: [x, y, z]`` or ``path: [[t_s, x, y, z], …]`` (exactly one)."""
    if r.has("center_mm") == r.has("path"):
        r.fail("give center_mm (where it stays) or path (where it moves), one of them")
    if r.has("center_mm"):
        return ((0.0,) + r.vec3("center_mm", bound=MAX_OBJECT_MM),)
    path: list[tuple[float, float, float, float]] = []
    for i, pt in enumerate(r.sequence("path")):
        key = f"path[{i}]"
        if not isinstance(pt, list) or len(pt) != 4:
            r.fail(f"must be [t_s, x, y, z], got {describe(pt)}", key)
        t = r.check_number(pt[0], f"{key}[0]", lo=0, hi=MAX_TIME_S)
        xyz = tuple(r.check_number(v, f"{key}[{k + 1}]", lo=-MAX_OBJECT_MM, hi=MAX_OBJECT_MM)
                    for k, v in enumerate(pt[1:]))
        if path and t <= path[-1][0]:
            r.fail(f"times must increase, got {t:g} after {path[-1][0]:g}", key)
        path.append((t, *xyz))  # type: ignore[arg-type]
    if not path:
        r.fail("must have at least one point", "path")
    return tuple(path)


def _bus_nodes(r: Reader) -> list[tuple[str, int]]:
    """The nodes a parsed bus fault names: its ``node``, or the node part of each ``id``."""
    if "node" in r.data:
        return [(r.where("node"), r.data["node"])]
    ids = r.data.get("id")
    if ids is None:
        return []
    if not isinstance(ids, list):
        return [(r.where("id"), ids)]
    return [(r.where(f"id[{k}]"), i) for k, i in enumerate(ids)]


def parse_scenario(data: Any, path: str = "<scenario>") -> Scenario:
    r = Reader(path, "", data)
    description = r.string("description", "") if r.has("description") else ""
    seed = r.integer("seed", 0, lo=0, hi=2**63 - 1)
    duration = r.number("duration_s", 0.0, lo=0, hi=3600)
    bus_readers = r.children("bus", [])
    bus = tuple(parse_fault(b) for b in bus_readers)
    bus_refs = tuple(ref for b in bus_readers for ref in _bus_nodes(b))
    plant = tuple(parse_plant_fault(p) for p in r.children("plant", []))
    loads = tuple(_read_load(ld) for ld in r.children("loads", []))
    screws = tuple(_read_screw(sc) for sc in r.children("screws", []))
    objects = tuple(_read_object(o) for o in r.children("objects", []))
    pipe = _read_pipe(r.child("pipe")) if r.has("pipe") else None
    r.finish()
    return Scenario(path, description, seed, bus, plant, loads, screws, duration, bus_nodes=bus_refs,
                    objects=objects, pipe=pipe)


def load_scenario(path: str | Path) -> Scenario:
    return parse_scenario(load_yaml(path), str(path))


def check_scenario(scenario: Scenario, cfg: RobotConfig) -> None:
    """Refuse names the robot does not have, before anything runs."""
    from . import SimRobot

    _check_bus_nodes(scenario, cfg)
    sim = SimRobot(cfg)
    apply_to_sim(scenario, sim)


def _check_bus_nodes(scenario: Scenario, cfg: RobotConfig) -> None:
    nodes = set(cfg.node_ids)
    known = ", ".join(str(n) for n in sorted(nodes))
    for where, ref in scenario.bus_nodes:
        if where.endswith(".node"):
            if ref not in nodes:
                raise ConfigError(f"{scenario.path}: {where}: robot {cfg.name!r} has no node {ref} (nodes: {known})")
            continue
        if ref in fp.BROADCAST_IDS:
            continue
        try:
            message, node = fp.split_id(ref)
        except ProtocolError:
            raise ConfigError(f"{scenario.path}: {where}: 0x{ref:03X} is no frame of the protocol") from None
        if node not in nodes:
            raise ConfigError(f"{scenario.path}: {where}: 0x{ref:03X} is {message} of node {node}, "
                              f"which robot {cfg.name!r} does not have (nodes: {known})")


def apply_to_sim(scenario: Scenario, sim: "SimRobot") -> None:
    p = scenario.path
    for i, f in enumerate(scenario.plant):
        sim.inject(f, f"{p}: plant[{i}]")
    for i, ld in enumerate(scenario.loads):
        if ld.chain not in sim.chains:
            raise ConfigError(f"{p}: loads[{i}].chain: no chain {short_repr(ld.chain)} (chains: {', '.join(sim.chains)})")
        n = sim.chains[ld.chain].cfg.n_joints
        if ld.unit > n:
            raise ConfigError(f"{p}: loads[{i}].unit: chain {ld.chain!r} has units 1..{n} (0: the tool tip), "
                              f"got {ld.unit}")
        sim.chains[ld.chain].loads.append(ld)
    for i, sc in enumerate(scenario.screws):
        if sc.chain not in sim.chains:
            raise ConfigError(f"{p}: screws[{i}].chain: no chain {short_repr(sc.chain)} (chains: {', '.join(sim.chains)})")
        n = sim.chains[sc.chain].cfg.n_joints
        if sc.joint > n:
            raise ConfigError(f"{p}: screws[{i}].joint: chain {sc.chain!r} has joints 1..{n}, got {sc.joint}")
        if sc.joint in sim.chains[sc.chain].screws:
            raise ConfigError(f"{p}: screws[{i}].joint: joint {sc.joint} of chain {sc.chain!r} already has a screw")
        sim.chains[sc.chain].screws[sc.joint] = sc
    if scenario.pipe is not None:
        if scenario.pipe.chain not in sim.chains:
            raise ConfigError(f"{p}: pipe.chain: no chain {short_repr(scenario.pipe.chain)} "
                              f"(chains: {', '.join(sim.chains)})")
        sim.chains[scenario.pipe.chain].pipe = scenario.pipe
    _apply_objects(scenario, sim)


def _apply_objects(scenario: Scenario, sim: "SimRobot") -> None:
    """Each object presses on the chains it names (all when none): it joins their loads."""
    for i, obj in enumerate(scenario.objects):
        for k, name in enumerate(obj.chains):
            if name not in sim.chains:
                raise ConfigError(f"{scenario.path}: objects[{i}].chains[{k}]: no chain {short_repr(name)} "
                                  f"(chains: {', '.join(sim.chains)})")
        for name, chain in sim.chains.items():
            if obj.holds(name):
                chain.loads.append(obj)
