"""Task files: the step kinds of the goal registry, strictly read, and a dry run against the
robot config.

```yaml
name: arm_soft_then_firm
steps:
  - reconfigure: {chain: arm, q_deg: [36, 72, 0, 288, 144]}   # whole chain, absolute
  - move_joint: {chain: arm, joint: 3, q_deg: 36}              # one joint, others stay
  - rotate_joint: {chain: arm, joint: 5, delta_deg: -72}       # relative (allowed when uncertain)
  - stiffness: {chain: arm, tension_n: firm}                   # N, a preset, slack or auto
  - wait: {seconds: 0.5, load: {force_n: [0, 0, -5], unit: 0}} # a load declared from here on
  - set_estimate: {chain: arm, q_deg: [36, 72, 36, null, 144]} # someone looked (null: as it is)
  - locate: {chain: arm, tip_mm: [18.4, 104.7, 69.5], tolerance_mm: 1}
```
Each step is a mapping with one key, the kind (``goals/registry.py``); its body names the chain
(optional when the robot has one) and the kind's fields, and may declare the load expected while
it runs and after it (``load: {force_n: [fx, fy, fz], unit: K, offset_mm: [x, y, z]}``, or
``load: none``). The whole file is checked before anything moves (``plcd`` refuses a task that
fails, exit 2): every step is walked through the dry run (``dryrun.py``). Every error names the
file and the step: ``config/tasks/x.yaml: steps[1].reconfigure.q_deg[2]: must be a multiple of
36°, got 40``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from plc_ctrl.config import ConfigError, RobotConfig
from plc_ctrl.reader import Reader, load_yaml

from .dryrun import DryRun, StepPlan
from .estimate import Estimate
from .goals.registry import GoalKind, kinds
from .planner import PlanError

__all__ = ["Task", "TaskError", "StepPlan", "MAX_STEPS", "parse_task", "load_task", "read_step", "step_kinds"]

# A task is a plan an operator reads (the shipped ones have at most 11 steps); a longer list is
# a mistake or an attack: its goals would cross to the control process in one piece.
MAX_STEPS = 1000


class TaskError(ConfigError):
    pass


@dataclass(frozen=True)
class Task:
    path: str
    name: str
    goals: tuple[Any, ...]
    joint_moves: int  # from the dry run: release/rotate/relock cycles the task will take
    plan: tuple[StepPlan, ...] = ()


def step_kinds() -> list[str]:
    """The task format's step kinds, by name, in its order."""
    return list(kinds())


def read_step(r: Reader, i: int, raw: Any, cfg: RobotConfig) -> tuple[GoalKind, Any]:
    known = kinds()
    where = f"steps[{i}]"
    if not isinstance(raw, dict) or len(raw) != 1:
        r.fail(f"must be a mapping with one key of {', '.join(step_kinds())}", where)
    (name, body), = raw.items()
    if name not in known:
        r.fail(f"unknown step {name!r} (known: {', '.join(step_kinds())})", where)
    s = r.item("steps", i, body if body is not None else {})
    s.path = f"{where}.{name}"
    goal = known[name].read(s, cfg, where)
    s.finish()
    return known[name], goal


def parse_task(data: Any, cfg: RobotConfig, path: str = "<task>", start: Estimate | None = None) -> Task:
    """Read a task and dry-run it from ``start`` (default: the config's initial angles, all known)."""
    try:
        return _parse_task(data, cfg, path, start)
    except TaskError:
        raise
    except ConfigError as e:
        raise TaskError(str(e)) from None


def _parse_task(data: Any, cfg: RobotConfig, path: str, start: Estimate | None) -> Task:
    r = Reader(path, "", data)
    name = r.string("name")
    r.raw("description", "")
    steps = r.sequence("steps")
    if not steps:
        r.fail("must list at least one step", "steps")
    if len(steps) > MAX_STEPS:
        r.fail(f"at most {MAX_STEPS} steps in a task, got {len(steps)}: split it into several", "steps")
    dry = DryRun(cfg, start)
    goals: list[Any] = []
    plan: list[StepPlan] = []
    for i, raw in enumerate(steps):
        kind, goal = read_step(r, i, raw, cfg)
        try:
            plan.append(dry.step(goal))
        except PlanError as e:
            raise TaskError(f"{path}: steps[{i}].{kind.name}: {e}") from None
        goals.append(dry.prepared(goal))
    r.finish()
    return Task(path, name, tuple(goals), sum(len(p.moves) for p in plan), tuple(plan))


def load_task(path: str | Path, cfg: RobotConfig, start: Estimate | None = None) -> Task:
    return parse_task(load_yaml(path), cfg, str(path), start)
