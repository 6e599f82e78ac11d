"""Task files: schema, strict parsing, and a dry run against the robot config.

```yaml
name: arm_reconfigure
steps:
  - reconfigure: {chain: arm, q_deg: [36, 72, 0, 288, 144]}
  - move_joint: {chain: arm, joint: 3, q_deg: 36}
  - wait: {seconds: 0.5}
```
``chain`` may be left out when the robot has one chain. Every error names the file and the
step: ``config/tasks/x.yaml: steps[1].reconfigure.q_deg[2]: must be a multiple of 36°, got 40``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from plc_ctrl.config import ConfigError, RobotConfig, _Reader, load_yaml
from plc_ctrl.control.controller import Goal, MoveJoint, Reconfigure, Wait
from plc_ctrl.control.planner import PlanError, angle_to_tooth, plan_reconfiguration


class TaskError(ConfigError):
    pass


@dataclass(frozen=True)
class Task:
    path: str
    name: str
    goals: tuple[Goal, ...]
    joint_moves: int  # from the dry run: release/rotate/relock cycles the task will take


_STEP_KINDS = ("reconfigure", "move_joint", "wait")


def parse_task(data: Any, cfg: RobotConfig, path: str = "<task>") -> Task:
    try:
        return _parse_task(data, cfg, path)
    except TaskError:
        raise
    except ConfigError as e:
        raise TaskError(str(e)) from None


def _parse_task(data: Any, cfg: RobotConfig, path: str) -> Task:
    r = _Reader(path, "", data)
    name = r.string("name")
    r.raw("description", "")
    steps = r.sequence("steps")
    if not steps:
        r.fail("must list at least one step", "steps")
    goals: list[Goal] = []
    expected = {c.name: [angle_to_tooth(q, c.teeth) for q in c.initial_q_rad] for c in cfg.chains}
    moves = 0
    for i, raw in enumerate(steps):
        where = f"steps[{i}]"
        if not isinstance(raw, dict) or len(raw) != 1:
            raise TaskError(f"{path}: {where}: must be a mapping with one key of {', '.join(_STEP_KINDS)}")
        (kind, body), = raw.items()
        if kind not in _STEP_KINDS:
            raise TaskError(f"{path}: {where}: unknown step {kind!r} (known: {', '.join(_STEP_KINDS)})")
        s = r.item("steps", i, body if body is not None else {})
        s.path = f"{where}.{kind}"
        if kind == "wait":
            goals.append(Wait(s.number("seconds", lo=0, hi=3600), where))
            s.finish()
            continue
        chain = _chain(s, cfg)
        if kind == "reconfigure":
            q = s.sequence("q_deg")
            if len(q) != chain.n_joints:
                s.fail(f"chain {chain.name!r} has {chain.n_joints} joints, got {len(q)} angles", "q_deg")
            teeth = [_tooth(s, f"q_deg[{k}]", v, chain.teeth) for k, v in enumerate(q)]
            goal: Goal = Reconfigure(chain.name, tuple(t * chain.tooth_rad for t in teeth), where)
        else:
            joint = s.integer("joint", lo=1, hi=chain.n_joints)
            tooth = _tooth(s, "q_deg", s.raw("q_deg"), chain.teeth)
            teeth = list(expected[chain.name])
            teeth[joint - 1] = tooth
            goal = MoveJoint(chain.name, joint, tooth * chain.tooth_rad, where)
        s.finish()
        try:
            plan = plan_reconfiguration(chain, expected[chain.name], teeth)
        except PlanError as e:
            raise TaskError(f"{path}: {where}.{kind}: {e}") from None
        moves += len(plan)
        expected[chain.name] = teeth
        goals.append(goal)
    r.finish()
    return Task(path, name, tuple(goals), moves)


def _chain(s: _Reader, cfg: RobotConfig):
    name = s.raw("chain", None)
    if name is not None and not isinstance(name, str):
        s.fail(f"must be a chain name, got {name!r}", "chain")
    try:
        return cfg.chain(name)
    except ConfigError as e:
        msg = str(e).split(": ", 1)[-1]
        s.fail(msg, "chain")
        raise  # unreachable: fail raises


def _tooth(s: _Reader, key: str, v: Any, teeth: int) -> int:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        s.fail(f"must be an angle in degrees, got {v!r}", key)
    try:
        return angle_to_tooth(math.radians(v), teeth)
    except PlanError:
        s.fail(f"must be a multiple of {360 / teeth:g}° (a tooth), got {v:g}", key)
        raise


def load_task(path: str | Path, cfg: RobotConfig) -> Task:
    return parse_task(load_yaml(path), cfg, str(path))
