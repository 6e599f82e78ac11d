"""Sequential reconfiguration (paper §III-D), and the order its moves run in.

To go from q to q*, for each joint that differs: all others locked → release it → rotate by
the shortest multiple of 360°/N → relock → verify. Joints of a multi-joint tendon group free
together, so none of them can be moved alone: such a plan is refused.

With a declared load, the order matters: every configuration the plan passes (each tooth between
moves, each tooth a rotating joint passes) must hold it (``lever.py``). ``choose_order`` takes the
given order when it holds, else weighs every order (a search over the subsets of moves done, up to
``EXACT_ORDER_MOVES``; greedy beyond) and returns one that holds, or the first overload.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from plc_ctrl.config import ChainConfig, TendonGroupConfig

from .goals.common import DeclaredLoad
from .lever import Overload, first_overload, holds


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


EXACT_ORDER_MOVES = 12  # up to this many moves every order is weighed (a DP over subsets); greedy beyond


def _teeth_rad(chain: ChainConfig, teeth: np.ndarray) -> np.ndarray:
    return (np.asarray(teeth) % chain.teeth) * chain.tooth_rad


def _rotation_path_teeth(mv: JointMove) -> np.ndarray:
    """The teeth a rotating joint passes, its start and end included (signed, unwrapped)."""
    step = 1 if mv.delta_teeth > 0 else -1
    return mv.from_tooth + step * np.arange(abs(mv.delta_teeth) + 1)


class _Steps:
    """Which steps of a reconfiguration hold the load, over subsets of moves done (bit i: move i)."""

    def __init__(self, chain, from_teeth, moves, tensions_n, holding_groups, load, safety_factor):
        self.chain, self.moves = chain, moves
        self.args = (tensions_n, load, safety_factor)
        self.base = np.array(from_teeth)
        self.holds_all = np.array([chain.group_of_joint(j).name in holding_groups
                                   for j in range(1, chain.n_joints + 1)])

    def teeth(self, masks: np.ndarray) -> np.ndarray:
        t = np.repeat(self.base[None, :], len(masks), axis=0)
        for i, mv in enumerate(self.moves):  # a loop over moves, vectorised over subsets
            t[:, mv.joint - 1] = np.where(masks >> i & 1, mv.to_tooth, mv.from_tooth)
        return t

    def config_ok(self, masks: np.ndarray) -> np.ndarray:
        return holds(self.chain, _teeth_rad(self.chain, self.teeth(masks)), self.args[0], self.holds_all,
                     *self.args[1:])

    def step_ok(self, masks: np.ndarray, i: int) -> np.ndarray:
        """From subset ``masks`` (without i), move i holds all the way round and where it ends."""
        mv = self.moves[i]
        path = _rotation_path_teeth(mv)
        q = np.repeat(self.teeth(masks)[:, None, :], len(path), axis=1)
        q[:, :, mv.joint - 1] = path[None, :]
        holding = self.holds_all.copy()
        for j in self.chain.group_of_joint(mv.joint).joints:
            holding[j - 1] = False
        turning = holds(self.chain, _teeth_rad(self.chain, q), self.args[0], holding, *self.args[1:]).all(axis=1)
        return turning & self.config_ok(masks | 1 << i)

    def overload_of(self, masks_done: list[int], i: int) -> Overload | None:
        """The overload of the step from subset ``masks_done[-1]`` with move i (for the message)."""
        mask = masks_done[-1]
        mv = self.moves[i]
        path = _rotation_path_teeth(mv)
        q = np.repeat(self.teeth(np.array([mask]))[0][None, :], len(path), axis=0)
        q[:, mv.joint - 1] = path
        holding = self.holds_all.copy()
        for j in self.chain.group_of_joint(mv.joint).joints:
            holding[j - 1] = False
        tensions_n, load, sf = self.args
        return (first_overload(self.chain, _teeth_rad(self.chain, q), tensions_n, holding, load, sf)
                or first_overload(self.chain, _teeth_rad(self.chain, self.teeth(np.array([mask | 1 << i]))),
                                  tensions_n, self.holds_all, load, sf))


def choose_order(chain: ChainConfig, from_teeth: list[int], moves: list[JointMove], tensions_n: dict[str, float],
                 holding_groups: set[str], load: DeclaredLoad | None,
                 safety_factor: float) -> tuple[list[JointMove], Overload | None]:
    """An order of ``moves`` whose every configuration holds the declared load: each tooth
    configuration between moves (every group in ``holding_groups`` locked) and each tooth the
    rotating joint passes (its own group released). The given order when it works; otherwise
    the first, in the given order's preference, of those that do — over every order (a DP over
    the ``2^m`` subsets of moves done) for up to ``EXACT_ORDER_MOVES`` moves, greedily beyond.
    Returns ``(order, None)``, or ``(moves, the first overload of the given order)``."""
    if load is None or not moves:
        return list(moves), None
    m = len(moves)
    st = _Steps(chain, from_teeth, moves, tensions_n, holding_groups, load, safety_factor)
    zero = np.array([0])
    if not st.config_ok(zero)[0]:
        return list(moves), first_overload(chain, _teeth_rad(chain, st.base)[None, :], tensions_n, st.holds_all,
                                           load, safety_factor)
    given_fail, mask = None, 0
    for i in range(m):
        if not st.step_ok(np.array([mask]), i)[0]:
            given_fail = st.overload_of([mask], i)
            break
        mask |= 1 << i
    if given_fail is None:
        return list(moves), None
    if m > EXACT_ORDER_MOVES:
        return _greedy_order(st, given_fail)
    full = (1 << m) - 1
    masks = np.arange(full + 1)
    ok = np.zeros((full + 1, m), bool)
    for i in range(m):  # one vectorised check per move over every subset without it
        without = masks[(masks >> i & 1) == 0]
        ok[without, i] = st.step_ok(without, i)
    completable = np.zeros(full + 1, bool)
    completable[full] = True
    popcount = np.array([bin(x).count("1") for x in masks])
    for level in range(m - 1, -1, -1):  # by number of moves done, last first
        lm = masks[popcount == level]
        nxt = lm[:, None] | (1 << np.arange(m))[None, :]
        completable[lm] = (ok[lm] & completable[nxt]).any(axis=1)
    if not completable[0]:
        return list(moves), given_fail
    order, mask = [], 0
    while mask != full:
        i = next(k for k in range(m) if ok[mask, k] and completable[mask | 1 << k])
        order.append(moves[i])
        mask |= 1 << i
    return order, None


def _greedy_order(st: _Steps, given_fail: Overload) -> tuple[list[JointMove], Overload | None]:
    left, mask, order = list(range(len(st.moves))), 0, []
    while left:
        i = next((k for k in left if st.step_ok(np.array([mask]), k)[0]), None)
        if i is None:
            return list(st.moves), given_fail
        order.append(st.moves[i])
        mask |= 1 << i
        left.remove(i)
    return order, None
