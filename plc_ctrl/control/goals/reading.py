"""What the kinds' task-file readers share: the chain a step names, a tooth angle, the step's
declared load, a ``chains:`` mapping, a chain's list of angles. Errors name the file and the key
path: ``task.yaml: steps[1].stiffness.tension_n: …``.
"""

from __future__ import annotations

import math
from typing import Any

from plc_ctrl.config import ChainConfig, ConfigError, RobotConfig
from plc_ctrl.reader import Reader, short_repr

from ..planner import PlanError, angle_to_tooth
from .common import KEEP_LOAD, DeclaredLoad

MAX_FORCE_N = 10_000.0
MAX_LENGTH_MM = 10_000.0
MAX_TURN_DEG = 3600.0  # ten turns in one rotate_joint


def read_chain(s: Reader, cfg: RobotConfig) -> ChainConfig:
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


def read_tooth(s: Reader, key: str, v: Any, teeth: int) -> int:
    v = s.check_number(v, key, lo=-MAX_TURN_DEG, hi=MAX_TURN_DEG)
    try:
        return angle_to_tooth(math.radians(v), teeth)
    except PlanError:
        s.fail(f"must be a multiple of {360 / teeth:g}° (a tooth), got {v:g}", key)
        raise


def read_load(s: Reader, cfg: RobotConfig, chain: ChainConfig | None):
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


def per_chain(s: Reader, cfg: RobotConfig, read_one) -> list:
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


def read_angles(s: Reader, key: str, chain: ChainConfig, q) -> tuple[float, ...]:
    if not isinstance(q, list):
        s.fail(f"must be a list of {chain.n_joints} angles, got {short_repr(q)}", key)
    if len(q) != chain.n_joints:
        s.fail(f"chain {chain.name!r} has {chain.n_joints} joints, got {len(q)} angles", key)
    return tuple(read_tooth(s, f"{key}[{k}]", v, chain.teeth) * chain.tooth_rad for k, v in enumerate(q))
