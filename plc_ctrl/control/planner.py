"""Sequential reconfiguration (paper §III-D).

To go from q to q*, for each joint that differs: all others locked → release it → rotate by
the shortest multiple of 360°/N → relock → verify. Joints of a multi-joint tendon group free
together, so none of them can be moved alone: such a plan is refused.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from plc_ctrl.config import ChainConfig, TendonGroupConfig


class PlanError(ValueError):
    pass


@dataclass(frozen=True)
class JointMove:
    chain: str
    joint: int  # 1-based
    group: str
    from_tooth: int
    delta_teeth: int  # signed, shortest way round
    teeth: int

    @property
    def to_tooth(self) -> int:
        return (self.from_tooth + self.delta_teeth) % self.teeth

    @property
    def delta_rad(self) -> float:
        return self.delta_teeth * 2.0 * math.pi / self.teeth


def shortest_delta_teeth(from_tooth: int, to_tooth: int, teeth: int) -> int:
    """The signed tooth count in (-N/2, N/2] that turns from_tooth into to_tooth (288° from 0° is −72°)."""
    d = (to_tooth - from_tooth) % teeth
    return d - teeth if d > teeth // 2 else d


def angle_to_tooth(q_rad: float, teeth: int, tolerance_rad: float = 1e-6) -> int:
    """The tooth index of an angle that must sit on a tooth; PlanError if it does not."""
    step = 2.0 * math.pi / teeth
    k = q_rad / step
    if abs(k - round(k)) * step > tolerance_rad:
        raise PlanError(f"{math.degrees(q_rad):g}° is not a multiple of {360 / teeth:g}° (a tooth)")
    return int(round(k)) % teeth


def programmed_hold_problem(g: TendonGroupConfig, tension: float | str) -> str | None:
    """Why a group programmed to ``tension`` (N, or "slack") may not count as locked while
    another joint of its chain moves (invariant 9), or None."""
    if tension == "slack":
        return f"group {g.name!r} is slack: stiffen it first (stiffness: {{tension_n: …}})"
    if float(tension) < g.lock_tension_min_n:
        return (f"group {g.name!r} is soft ({float(tension):g} N < its lock_tension_min_n "
                f"{g.lock_tension_min_n:g} N): stiffen it first")
    return None


def moves_hold_problem(chain: ChainConfig, moves: list[JointMove], programmed: dict[str, float | str]) -> str | None:
    """Why a plan may not run with the groups as programmed: while a joint moves, every other
    group of its chain must hold."""
    for mv in moves:
        own = chain.group_of_joint(mv.joint).name
        for g in chain.groups:
            if g.name != own:
                why = programmed_hold_problem(g, programmed[g.name])
                if why:
                    return f"chain {chain.name!r}: cannot move joint {mv.joint}: {why}"
    return None


def plan_reconfiguration(chain: ChainConfig, from_teeth: list[int], to_teeth: list[int]) -> list[JointMove]:
    n = chain.n_joints
    if len(from_teeth) != n or len(to_teeth) != n:
        raise PlanError(f"chain {chain.name!r} has {n} joints, got {len(from_teeth)} and {len(to_teeth)} angles")
    moves = []
    for j in range(1, n + 1):
        a, b = from_teeth[j - 1] % chain.teeth, to_teeth[j - 1] % chain.teeth
        if a == b:
            continue
        group = chain.group_of_joint(j)
        if group.is_multi_joint:
            joints = f"{group.joints[0]}–{group.joints[-1]}" if len(group.joints) > 2 else str(group.joints)
            raise PlanError(f"chain {chain.name!r} joint {j} is in tendon group {group.name!r} with joints "
                            f"{joints}: they free together, so joint {j} cannot be moved on its own")
        moves.append(JointMove(chain.name, j, group.name, a, shortest_delta_teeth(a, b, chain.teeth), chain.teeth))
    return moves
