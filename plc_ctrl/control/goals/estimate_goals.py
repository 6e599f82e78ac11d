"""Recovery goals: make uncertain joints known again.

- ``set_estimate: {chain, q_deg}`` (state ESTIMATE): someone looked; those joints are at those
  angles (``null`` leaves a joint as it is). The joints must be locked: a slack joint would not
  stay where it was seen.
- ``locate: {chain, tip_mm, tolerance_mm}`` (state LOCATE): a measured tool tip. Every tooth
  configuration whose tip is within the tolerance and which agrees with every known joint: one →
  adopted, its joints known; several → listed in an event, the joints stay uncertain.
"""

from __future__ import annotations

import math

import numpy as np

from ..planner import PlanError
from .base import Executor
from .kinds import Locate, SetEstimate


def locate_key(chain, known_rad) -> tuple:
    """What a locate's search depends on besides the goal: which joints are known, at which tooth."""
    return tuple(None if math.isnan(q) else int(round(q / chain.tooth_rad)) % chain.teeth for q in known_rad)


def search_locate(chain, goal: Locate, known_rad: np.ndarray):
    """Every tooth configuration within the goal's tolerance of its tip that agrees with the known
    joints (``known_rad``: NaN where unknown): ``model.locate``'s search, in the chain's frame."""
    from plc_ctrl.model.locate import locate_configurations

    geometry = chain.geometry()  # the tip is measured in the robot frame
    return locate_configurations(geometry, geometry.to_chain_mm(np.asarray(goal.tip_mm, float)), goal.tolerance_mm,
                                 known_rad)


def prepared_locate(chain, goal: Locate, known_rad: np.ndarray, plan_in_tick: bool):
    """The dry run's search when the estimate is the one it searched from; else searched now where
    that is allowed (lockstep), else PlanError: the search is not run in a control tick."""
    key = locate_key(chain, known_rad)
    if goal.located is not None and goal.located[0] == key:
        return goal.located[1]
    if not plan_in_tick:
        raise PlanError(f"chain {chain.name!r}: the known joints are not those the dry run searched from "
                        f"(teeth {['?' if k is None else k for k in key]}): the search is not run in a control tick "
                        f"(it would make the tick late): submit the locate again")
    return search_locate(chain, goal, known_rad)


class SetEstimateExecutor(Executor):
    state = "ESTIMATE"

    def start(self, now_s: float) -> None:
        ctl, g = self.ctl, self.goal
        assert isinstance(g, SetEstimate)
        chain = ctl.cfg.chain(g.chain)
        joints = [j for j, q in enumerate(g.q_rad, start=1) if q is not None]
        for j in joints:
            drv = ctl.tendons[chain.group_of_joint(j).name]
            if drv.slack or ctl.joints[(chain.name, j)].state != "LOCKED":  # type: ignore[attr-defined]
                self.refuse(f"chain {chain.name!r} joint {j} is not locked (group {drv.name!r} "
                            f"{'is slack' if drv.slack else 'is moving'}): lock it before saying where it is")
                return
        ctl.event("goal_started", where=g.where, kind="set_estimate", chain=chain.name, joints=joints)
        ctl.adopt(chain.name, {j: g.q_rad[j - 1] for j in joints}, "set_estimate", now_s)
        self.needed = {chain.name: set(joints)}
        self.joints = joints
        self.finish()

    def fields(self) -> dict:
        return {"chain": self.goal.chain, "joints_known": list(getattr(self, "joints", []))}


class LocateExecutor(Executor):
    state = "LOCATE"

    def start(self, now_s: float) -> None:
        ctl, g = self.ctl, self.goal
        assert isinstance(g, Locate)
        chain = ctl.cfg.chain(g.chain)
        est = ctl.estimate
        known = np.array([q if est.known(chain.name, j) else np.nan
                          for j, q in enumerate(est.q_rad[chain.name], start=1)], float)
        self.unknown = [j for j in range(1, chain.n_joints + 1) if not est.known(chain.name, j)]
        for j in self.unknown:
            drv = ctl.tendons[chain.group_of_joint(j).name]
            if drv.slack or ctl.joints[(chain.name, j)].state != "LOCKED":  # type: ignore[attr-defined]
                self.refuse(f"chain {chain.name!r} joint {j} is not locked (group {drv.name!r} "
                            f"{'is slack' if drv.slack else 'is moving'}): a compliant joint is on no tooth to find")
                return
        try:
            res = prepared_locate(chain, g, known, ctl.plan_in_tick)
        except PlanError as e:
            self.refuse(str(e))
            return
        self.matches = int(res.count)
        listed = [[round(math.degrees(x) % 360.0, 6) for x in q] for q in res.q_rad]
        ctl.event("locate", where=g.where, chain=chain.name, tip_mm=list(g.tip_mm), tolerance_mm=g.tolerance_mm,
                  unknown=self.unknown, matches=self.matches, exact_count=bool(res.exact_count),
                  configurations=listed, best_error_mm=round(float(res.best_error_mm), 4))
        if self.matches == 1 and res.exact_count:
            q = res.q_rad[0]
            ctl.adopt(chain.name, {j: float(q[j - 1]) for j in self.unknown}, "locate", now_s)
            self.needed = {chain.name: set(self.unknown)}
            self.finish()
        elif self.matches == 0:
            self.fail(f"chain {chain.name!r}: no tooth configuration that agrees with the known joints puts the tip "
                      f"within {g.tolerance_mm:g} mm of {list(g.tip_mm)} (nearest {float(res.best_error_mm):.2f} mm)")
        else:
            more = "" if res.exact_count else "at least "
            self.fail(f"chain {chain.name!r}: {more}{self.matches} tooth configurations fit the tip within "
                      f"{g.tolerance_mm:g} mm: joints {self.unknown} stay uncertain (a smaller tolerance, or "
                      f"set_estimate on some of them, may tell them apart)")

    def fields(self) -> dict:
        return {"chain": self.goal.chain, "matches": getattr(self, "matches", None),
                "unknown": list(getattr(self, "unknown", []))}
