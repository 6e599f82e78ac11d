"""Plant and sensor faults for the simulator, scheduled on the simulation clock.

Each fault is active on ``[start_s, end_s)``. Kinds:

- ``tendon_snap``   (group): the tendon breaks: its tension is 0 from then on, its joints free.
- ``stuck_actuator`` (node): a tendon actuator stops moving.
- ``jammed_joint``  (chain, joint): the joint will not turn; driving it stalls the shaft.
- ``sensor_bias``   (node, signal, value): a constant offset on one status signal.
- ``sensor_spike``  (node, signal, value): the offset only on the first status sample in the window.
- ``hand_turn``     (chain, joint, value): someone turns the joint by ``value`` degrees by hand, once,
                    at ``start_s`` — only if its ring is not meshed then (a locked joint does not
                    give); the motor is back-driven through the shaft.
- ``worn_teeth``    (chain, joint, value): the joint's teeth hold only ``value`` (0..1) of the torque
                    the tooth-flank model gives them (worn or chipped flanks: the controller's model
                    does not know).

Signals: ``tension_n`` or ``position_mm`` (tendon nodes), ``angle_rad`` or ``torque_nmm`` (shaft).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from plc_ctrl.reader import ConfigError, Reader, short_repr

if TYPE_CHECKING:
    from . import SimRobot

KINDS = ("tendon_snap", "stuck_actuator", "jammed_joint", "sensor_bias", "sensor_spike", "hand_turn", "worn_teeth")
MAX_HAND_TURN_DEG = 3600.0
MAX_TIME_S = 1e6  # start_s, end_s: about eleven days of simulated time
MAX_SENSOR_OFFSET = 1e4  # N, mm, rad or N·mm: beyond what any status signal can carry
SIGNALS = {"tension_n", "position_mm", "angle_rad", "torque_nmm"}


@dataclass(frozen=True)
class PlantFault:
    kind: str
    start_s: float = 0.0
    end_s: float = math.inf
    group: str | None = None
    node: int | None = None
    chain: str | None = None
    joint: int | None = None
    signal: str | None = None
    value: float = 0.0

    def active(self, now_s: float) -> bool:
        return self.start_s <= now_s < self.end_s


def parse_plant_fault(r: Reader) -> PlantFault:
    kind = r.choice("kind", KINDS, what="plant fault")
    start = r.number("start_s", 0.0, lo=0, hi=MAX_TIME_S)
    end = r.number("end_s", lo=0, hi=MAX_TIME_S) if r.has("end_s") else math.inf
    if end <= start:
        r.fail(f"must be after start_s ({start:g}), got {end:g}", "end_s")
    f: dict[str, Any] = {"kind": kind, "start_s": start, "end_s": end}
    if kind == "tendon_snap":
        f["group"] = r.string("group")
    elif kind == "stuck_actuator":
        f["node"] = r.integer("node", lo=1, hi=127)
    elif kind in ("jammed_joint", "hand_turn", "worn_teeth"):
        f["chain"] = r.string("chain")
        f["joint"] = r.integer("joint", lo=1, hi=1000)
        if kind == "hand_turn":
            f["value"] = r.number("value", lo=-MAX_HAND_TURN_DEG, hi=MAX_HAND_TURN_DEG)
        elif kind == "worn_teeth":
            f["value"] = r.number("value", lo=0.0, hi=1.0)
    else:
        f["node"] = r.integer("node", lo=1, hi=127)
        f["signal"] = r.choice("signal", sorted(SIGNALS), what="signal")
        f["value"] = r.number("value", lo=-MAX_SENSOR_OFFSET, hi=MAX_SENSOR_OFFSET)
    r.finish()
    return PlantFault(**f)


def check_against(fault: PlantFault, sim: "SimRobot", where: str) -> None:
    """Refuse a fault that names a group, node, chain or joint the robot does not have."""
    cfg = sim.cfg
    if fault.group is not None and fault.group not in {g.name for g in cfg.groups}:
        groups = ", ".join(g.name for g in cfg.groups)
        raise ConfigError(f"{where}.group: no tendon group {short_repr(fault.group)} (groups: {groups})")
    if fault.node is not None and fault.node not in sim.nodes:
        raise ConfigError(f"{where}.node: no node {fault.node} (nodes: {', '.join(map(str, sorted(sim.nodes)))})")
    if fault.kind == "stuck_actuator" and fault.node in sim.nodes and sim.nodes[fault.node].kind.name != "TENDON":
        raise ConfigError(f"{where}.node: node {fault.node} is not a tendon actuator")
    if fault.chain is not None:
        if fault.chain not in sim.chains:
            raise ConfigError(f"{where}.chain: no chain {short_repr(fault.chain)} (chains: {', '.join(sim.chains)})")
        n = sim.chains[fault.chain].cfg.n_joints
        if not 1 <= (fault.joint or 0) <= n:
            raise ConfigError(f"{where}.joint: chain {fault.chain!r} has joints 1..{n}, got {fault.joint}")
    if fault.signal is not None and fault.node in sim.nodes:
        node = sim.nodes[fault.node]
        ok = {"tension_n", "position_mm"} if node.kind.name == "TENDON" else {"angle_rad", "torque_nmm"}
        if fault.signal not in ok:
            raise ConfigError(f"{where}.signal: node {fault.node} ({node.kind.name.lower()}) has no {fault.signal!r}")
