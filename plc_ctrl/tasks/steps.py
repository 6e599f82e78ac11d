"""Task steps → goals: the schema of every step kind, strictly read.

Each step is a mapping with one key, the kind; its body names the chain (optional when the robot
has one) and the kind's fields, and may declare the load expected while it runs and after it
(``load: {force_n: [fx, fy, fz], unit: K, offset_mm: [x, y, z]}``, or ``load: none``). Errors
name the file and the key path: ``task.yaml: steps[1].stiffness.tension_n: …``.
"""

from __future__ import annotations

import math
from typing import Any, Callable

from plc_ctrl.config import RESERVED_TENSIONS, ChainConfig, ConfigError, RobotConfig
from plc_ctrl.reader import Reader as _Reader
from plc_ctrl.control.goals.kinds import (
    AUTO,
    KEEP_LOAD,
    SLACK,
    DeclaredLoad,
    Goal,
    Locate,
    MoveJoint,
    OnChains,
    Reach,
    Reconfigure,
    RotateJoint,
    Screw,
    SetEstimate,
    SetStiffness,
    Wait,
)
from plc_ctrl.control.planner import PlanError, angle_to_tooth
from plc_ctrl.control.reach import COSTS, METHODS
from plc_ctrl.reader import short_repr

MAX_FORCE_N = 10_000.0
MAX_LENGTH_MM = 10_000.0
MAX_TURN_DEG = 3600.0  # ten turns in one rotate_joint


def read_chain(s: _Reader, cfg: RobotConfig) -> ChainConfig:
    name = s.raw("chain", None)
    if name is not None and not isinstance(name, str):
        s.fail(f"must be a chain name, got {name!r}", "chain")
    if name is None and len(cfg.chains) != 1:
        s.fail(f"the robot has {len(cfg.chains)} chains ({', '.join(c.name for c in cfg.chains)}): name one", "chain")
    try:
        return cfg.chain(name)
    except ConfigError as e:
        s.fail(str(e).split(": ", 1)[-1], "chain")
        raise  # unreachable: fail raises


def read_tooth(s: _Reader, key: str, v: Any, teeth: int) -> int:
    v = s.check_number(v, key, lo=-MAX_TURN_DEG, hi=MAX_TURN_DEG)
    try:
        return angle_to_tooth(math.radians(v), teeth)
    except PlanError:
        s.fail(f"must be a multiple of {360 / teeth:g}° (a tooth), got {v:g}", key)
        raise


def read_load(s: _Reader, cfg: RobotConfig, chain: ChainConfig | None):
    """The step's load change: a DeclaredLoad, None (``load: none``) or KEEP_LOAD (not given)."""
    if not s.has("load"):
        return KEEP_LOAD
    raw = s.raw("load")
    if raw is None or raw == "none":
        return None
    lr = s.child("load")
    if lr.has("chain") or chain is None:
        chain = read_chain(lr, cfg)
    force = lr.vec3("force_n", bound=MAX_FORCE_N)
    unit = lr.integer("unit", 0, lo=0, hi=chain.n_joints)
    offset = lr.vec3("offset_mm", [0.0, 0.0, 0.0], bound=MAX_LENGTH_MM)
    lr.finish()
    return DeclaredLoad(chain.name, force, unit, offset)


def _per_chain(s: _Reader, cfg: RobotConfig, read_one) -> list:
    """``chains: {name: value, …}`` → one sub-goal per chain (each chain at most once)."""
    if s.has("chain"):
        s.fail("give chain or chains, not both")
    cr = s.child("chains")
    if not cr.data:
        cr.fail("must name at least one chain")
    out = []
    for name in list(cr.data):
        try:
            chain = cfg.chain(name if isinstance(name, str) else None)
        except ConfigError as e:
            cr.fail(str(e).split(": ", 1)[-1], str(name))
        cr.used.add(name)
        out.append(read_one(cr, chain, str(name), cr.data[name]))
    return out


def _read_angles(s: _Reader, key: str, chain: ChainConfig, q) -> tuple[float, ...]:
    if not isinstance(q, list):
        s.fail(f"must be a list of {chain.n_joints} angles, got {short_repr(q)}", key)
    if len(q) != chain.n_joints:
        s.fail(f"chain {chain.name!r} has {chain.n_joints} joints, got {len(q)} angles", key)
    return tuple(read_tooth(s, f"{key}[{k}]", v, chain.teeth) * chain.tooth_rad for k, v in enumerate(q))


def _reconfigure(s: _Reader, cfg: RobotConfig, where: str) -> Goal:
    if s.has("chains"):
        goals = _per_chain(s, cfg, lambda cr, c, key, q: Reconfigure(c.name, _read_angles(cr, key, c, q), where))
        return OnChains(tuple(goals), where, read_load(s, cfg, None if len(cfg.chains) > 1 else cfg.chains[0]))
    chain = read_chain(s, cfg)
    return Reconfigure(chain.name, _read_angles(s, "q_deg", chain, s.raw("q_deg")), where, read_load(s, cfg, chain))


def _reach(s: _Reader, cfg: RobotConfig, where: str) -> Goal:
    tol = s.number("tolerance_mm", lo=0, lo_open=True, hi=1000) if s.has("tolerance_mm") else None
    s.used.add("tolerance_mm")
    cost = s.choice("cost", COSTS, "reference", what="cost")
    method = s.choice("method", METHODS, "auto", what="IK method")

    def target(r: _Reader, key: str, value) -> tuple[float, float, float]:
        probe = _Reader(r.file, r.path, {key: value})
        return probe.vec3(key, bound=MAX_LENGTH_MM)

    if s.has("chains"):
        goals = _per_chain(s, cfg, lambda cr, c, key, v: Reach(c.name, target(cr, key, v), tol, cost, method, where))
        return OnChains(tuple(goals), where, read_load(s, cfg, None if len(cfg.chains) > 1 else cfg.chains[0]))
    chain = read_chain(s, cfg)
    return Reach(chain.name, s.vec3("target_mm", bound=MAX_LENGTH_MM), tol, cost, method, where,
                 read_load(s, cfg, chain))


def _move_joint(s: _Reader, cfg: RobotConfig, where: str) -> Goal:
    chain = read_chain(s, cfg)
    joint = s.integer("joint", lo=1, hi=chain.n_joints)
    tooth = read_tooth(s, "q_deg", s.raw("q_deg"), chain.teeth)
    return MoveJoint(chain.name, joint, tooth * chain.tooth_rad, where, read_load(s, cfg, chain))


def _rotate_joint(s: _Reader, cfg: RobotConfig, where: str) -> Goal:
    chain = read_chain(s, cfg)
    joint = s.integer("joint", lo=1, hi=chain.n_joints)
    delta = s.number("delta_deg", lo=-MAX_TURN_DEG, hi=MAX_TURN_DEG)
    k = delta / (360.0 / chain.teeth)
    if abs(k - round(k)) > 1e-9:
        s.fail(f"must be a multiple of {360 / chain.teeth:g}° (a tooth), got {delta:g}", "delta_deg")
    return RotateJoint(chain.name, joint, round(k) * chain.tooth_rad, where, read_load(s, cfg, chain))


MAX_SCREW_TURNS = 50.0


def _screw(s: _Reader, cfg: RobotConfig, where: str) -> Goal:
    chain = read_chain(s, cfg)
    joint = s.integer("joint", lo=1, hi=chain.n_joints)
    direction = s.choice("direction", ("tighten", "loosen"), what="direction")
    turns = s.number("max_turns", lo=0, lo_open=True, hi=MAX_SCREW_TURNS)
    seat = s.number("seat_torque_nmm", lo=0, lo_open=True, hi=100_000)
    shaft = chain.shaft
    if seat > shaft.torque_limit_nmm:
        s.fail(f"{seat:g} N·mm is above the shaft torque_limit_nmm of chain {chain.name!r} ({shaft.torque_limit_nmm:g}): "
               f"the drive never exceeds its configured limit", "seat_torque_nmm")
    if seat <= 2.0 * shaft.friction_nmm:
        s.fail(f"{seat:g} N·mm is within twice the shaft's friction ({shaft.friction_nmm:g} N·mm): a joint turning "
               f"stiffly would read as seated", "seat_torque_nmm")
    return Screw(chain.name, joint, direction, turns, seat, where, read_load(s, cfg, chain))


def _wait(s: _Reader, cfg: RobotConfig, where: str) -> Goal:
    seconds = s.number("seconds", lo=0, hi=3600)
    chain = cfg.chains[0] if len(cfg.chains) == 1 else None
    return Wait(seconds, where, read_load(s, cfg, chain))


def _stiffness(s: _Reader, cfg: RobotConfig, where: str) -> Goal:
    chain = read_chain(s, cfg)
    if s.has("groups") and s.has("joints"):
        s.fail("give groups or joints, not both")
    if s.has("groups"):
        names = s.sequence("groups")
        known = [g.name for g in chain.groups]
        for i, n in enumerate(names):
            if n not in known:
                s.fail(f"chain {chain.name!r} has no tendon group {n!r} (groups: {', '.join(known)})", f"groups[{i}]")
        groups = tuple(dict.fromkeys(names))
    elif s.has("joints"):
        joints = s.sequence("joints")
        picked = []
        for i, j in enumerate(joints):
            if isinstance(j, bool) or not isinstance(j, int) or not 1 <= j <= chain.n_joints:
                s.fail(f"must be a joint number in 1..{chain.n_joints}, got {j!r}", f"joints[{i}]")
            picked.append(chain.group_of_joint(j).name)  # a joint of a multi-joint group: its whole group
        groups = tuple(dict.fromkeys(picked))
    else:
        groups = tuple(g.name for g in chain.groups)
    if not groups:
        s.fail("must name at least one group or joint")
    raw = s.raw("tension_n")
    presets = dict(cfg.stiffness_presets_n)
    preset = None
    if isinstance(raw, str):
        if raw in presets:
            preset, tension = raw, presets[raw]
        elif raw in RESERVED_TENSIONS:
            tension = SLACK if raw == "slack" else AUTO
        else:
            words = ", ".join(list(presets) + list(RESERVED_TENSIONS))
            s.fail(f"must be a tension in N or one of {words}, got {raw!r}", "tension_n")
    else:
        tension = s.number("tension_n", lo=0, lo_open=True, hi=1000)
    return SetStiffness(chain.name, groups, tension, where, read_load(s, cfg, chain), preset)


def _set_estimate(s: _Reader, cfg: RobotConfig, where: str) -> Goal:
    chain = read_chain(s, cfg)
    q = s.sequence("q_deg")
    if len(q) != chain.n_joints:
        s.fail(f"chain {chain.name!r} has {chain.n_joints} joints, got {len(q)} angles (null leaves one as it is)",
               "q_deg")
    out: list[float | None] = []
    for k, v in enumerate(q):
        out.append(None if v is None else read_tooth(s, f"q_deg[{k}]", v, chain.teeth) * chain.tooth_rad)
    if all(v is None for v in out):
        s.fail("names no joint (every angle is null)", "q_deg")
    return SetEstimate(chain.name, tuple(out), where, read_load(s, cfg, chain))


def _locate(s: _Reader, cfg: RobotConfig, where: str) -> Goal:
    chain = read_chain(s, cfg)
    tip = s.vec3("tip_mm", bound=MAX_LENGTH_MM)
    tol = s.number("tolerance_mm", 1.0, lo=0, lo_open=True, hi=100)
    return Locate(chain.name, tip, tol, where, read_load(s, cfg, chain))


STEP_KINDS: dict[str, Callable[[_Reader, RobotConfig, str], Goal]] = {
    "reconfigure": _reconfigure,
    "reach": _reach,
    "move_joint": _move_joint,
    "rotate_joint": _rotate_joint,
    "screw": _screw,
    "wait": _wait,
    "stiffness": _stiffness,
    "set_estimate": _set_estimate,
    "locate": _locate,
}


def read_step(r: _Reader, i: int, raw: Any, cfg: RobotConfig) -> tuple[str, Goal]:
    where = f"steps[{i}]"
    if not isinstance(raw, dict) or len(raw) != 1:
        r.fail(f"must be a mapping with one key of {', '.join(STEP_KINDS)}", where)
    (kind, body), = raw.items()
    if kind not in STEP_KINDS:
        r.fail(f"unknown step {kind!r} (known: {', '.join(STEP_KINDS)})", where)
    s = r.item("steps", i, body if body is not None else {})
    s.path = f"{where}.{kind}"
    goal = STEP_KINDS[kind](s, cfg, where)
    s.finish()
    return kind, goal
