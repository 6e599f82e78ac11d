"""Host-side safety limits and invariant checks (docs/architecture.md), pure functions."""

from __future__ import annotations

from typing import Mapping

from firmware_protocol import ParamId
from plc_ctrl.config import NODE_SPEED_MARGIN, ChainConfig, RobotConfig, TendonGroupConfig


def node_limits(cfg: RobotConfig) -> dict[int, list[tuple[ParamId, float]]]:
    """The limits the host writes into every node before enabling it (and reads back)."""
    out: dict[int, list[tuple[ParamId, float]]] = {}
    for c in cfg.chains:
        for g in c.groups:
            out[g.node_id] = [(ParamId.MAX_TENSION, g.max_tension_n),
                              (ParamId.MAX_SPEED, NODE_SPEED_MARGIN * g.max_speed_mm_s),
                              (ParamId.WATCHDOG_TIMEOUT, cfg.bus.node_watchdog_s)]
        s = c.shaft
        out[s.node_id] = [(ParamId.MAX_SPEED, NODE_SPEED_MARGIN * s.max_speed_rad_s),
                          (ParamId.TORQUE_LIMIT, s.torque_limit_nmm),
                          (ParamId.WATCHDOG_TIMEOUT, cfg.bus.node_watchdog_s)]
    return {k: [(pid, round(v, 3)) for pid, v in vs] for k, vs in out.items()}


def max_tendon_position_mm(g: TendonGroupConfig) -> float:
    """The actuator position at which the tendon reaches its configured maximum tension."""
    return g.slack_position_mm + g.max_tension_n / g.stiffness_n_per_mm


def clamp_tendon_position_mm(g: TendonGroupConfig, position_mm: float) -> float:
    """Invariant 2: never command a tendon position whose tension would exceed the maximum."""
    return min(position_mm, max_tendon_position_mm(g))


def shaft_may_turn(chain: ChainConfig, joints: Mapping[tuple[str, int], object]) -> bool:
    """Invariant 1: the shaft turns only while exactly one joint of its chain is free, that joint
    is ROTATING, and its tendon group serves it alone (a free multi-joint group never turns)."""
    not_locked = [j for j in range(1, chain.n_joints + 1) if joints[(chain.name, j)].state != "LOCKED"]  # type: ignore[attr-defined]
    if len(not_locked) != 1:
        return False
    j = not_locked[0]
    return joints[(chain.name, j)].state == "ROTATING" and not chain.group_of_joint(j).is_multi_joint  # type: ignore[attr-defined]
