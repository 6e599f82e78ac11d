"""The joint estimate: dead reckoning, with each joint known or uncertain.

There are no joint encoders. The host knows a joint's angle only by counting the shaft while
that joint alone was free; whatever could have moved a joint unseen (a ring lifted past a tooth,
a slack group, a fault or clear mid-move, a tooth-on-tooth relock, a restart mid-move, a stuck
actuator) makes it **uncertain**: its angle is kept as a guess, with the reason and the time.
Uncertain is honest; a joint that is not uncertain must equal the robot's angle.

``in_motion`` holds the joints whose move has begun (journaled before their tendon is
released) and is not verified yet: a journal that still lists one after a restart makes that
joint uncertain.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Iterable

from plc_ctrl.config import RobotConfig

JOURNAL_FORMAT = 2


@dataclass(frozen=True)
class Doubt:
    reason: str
    since_s: float


class Estimate:
    def __init__(self, cfg: RobotConfig, q_rad: dict[str, list[float]] | None = None):
        self.cfg = cfg
        self.q_rad: dict[str, list[float]] = {
            c.name: list(q_rad[c.name]) if q_rad and c.name in q_rad else list(c.initial_q_rad) for c in cfg.chains
        }
        self.doubts: dict[tuple[str, int], Doubt] = {}
        self.in_motion: set[tuple[str, int]] = set()

    # -- queries ---------------------------------------------------------------------------
    def known(self, chain: str, joint: int) -> bool:
        return (chain, joint) not in self.doubts

    def uncertain_joints(self, chain: str) -> list[int]:
        return sorted(j for (c, j) in self.doubts if c == chain)

    def doubt_of(self, chain: str, joint: int) -> Doubt | None:
        return self.doubts.get((chain, joint))

    def why_uncertain(self, chain: str, joints: Iterable[int]) -> str | None:
        """'joint 3 is uncertain (reason)' for the first uncertain joint among ``joints``, or None."""
        for j in sorted(joints):
            d = self.doubts.get((chain, j))
            if d is not None:
                return f"joint {j} is uncertain ({d.reason}, since t={d.since_s:g} s)"
        return None

    def q_deg(self) -> dict[str, list[float]]:
        return {c: [math.degrees(q) for q in qs] for c, qs in self.q_rad.items()}

    def tooth(self, chain: str, joint: int) -> int:
        c = self.cfg.chain(chain)
        return int(round(self.q_rad[chain][joint - 1] / c.tooth_rad)) % c.teeth

    def teeth(self, chain: str) -> list[int]:
        return [self.tooth(chain, j) for j in range(1, self.cfg.chain(chain).n_joints + 1)]

    # -- changes -----------------------------------------------------------------------------
    def doubt(self, chain: str, joints: Iterable[int], reason: str, now_s: float) -> list[int]:
        """Make joints uncertain (the first reason stays: it is the one that broke the chain of
        evidence); returns the joints that were known until now."""
        newly = []
        for j in sorted(set(joints)):
            if (chain, j) not in self.doubts:
                self.doubts[(chain, j)] = Doubt(reason, now_s)
                newly.append(j)
        return newly

    def trust(self, chain: str, joint: int, q_rad: float | None = None) -> bool:
        """Make a joint known (someone looked, or located it); True if it was uncertain."""
        if q_rad is not None:
            self.q_rad[chain][joint - 1] = q_rad
        return self.doubts.pop((chain, joint), None) is not None

    def snap(self, chain: str, joint: int) -> int:
        """A locked joint rests on a tooth: the estimate goes to the nearest one; its index."""
        c = self.cfg.chain(chain)
        k = int(round(self.q_rad[chain][joint - 1] / c.tooth_rad)) % c.teeth
        self.q_rad[chain][joint - 1] = k * c.tooth_rad
        return k

    def off_tooth_rad(self, chain: str, joint: int) -> float:
        c = self.cfg.chain(chain)
        q = self.q_rad[chain][joint - 1]
        return abs(q - round(q / c.tooth_rad) * c.tooth_rad)

    # -- the journal ---------------------------------------------------------------------------
    def journal_body(self, t_s: float) -> dict[str, Any]:
        uncertain: dict[str, dict[str, Any]] = {}
        for (c, j), d in sorted(self.doubts.items()):
            uncertain.setdefault(c, {})[str(j)] = {"reason": d.reason, "t": d.since_s}
        in_motion: dict[str, list[int]] = {}
        for c, j in sorted(self.in_motion):
            in_motion.setdefault(c, []).append(j)
        return {"format": JOURNAL_FORMAT, "robot": self.cfg.name,
                "joints": {c.name: c.n_joints for c in self.cfg.chains},
                "q_deg": {c: [round(x, 9) for x in qs] for c, qs in self.q_deg().items()},
                "uncertain": uncertain, "in_motion": in_motion, "t": t_s}

    def uncertain_report(self) -> tuple[dict[str, list[int]], dict[str, dict[str, str]]]:
        joints = {c.name: self.uncertain_joints(c.name) for c in self.cfg.chains}
        reasons = {c.name: {str(j): self.doubts[(c.name, j)].reason for j in joints[c.name]} for c in self.cfg.chains}
        return joints, reasons
