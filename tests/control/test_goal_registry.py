"""The goal registry: a kind is one module, registered once, and everything derives from it.

A kind that lacks a part is refused when it registers, naming the kind and the part; the step
kinds, the robot machine's states, the dry run and the executors come from the registry; and a
kind added from outside the package (as a new module would add it) runs end to end.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, ClassVar

import pytest

from plc_ctrl.config import load_config
from plc_ctrl.control import states
from plc_ctrl.control.dryrun import StepPlan
from plc_ctrl.control.goals import registry
from plc_ctrl.control.goals.base import Executor
from plc_ctrl.control.goals.registry import GoalKind, GoalKindError, goal_states, kind_of, kinds, register
from plc_ctrl.control.goals.wait import Wait
from plc_ctrl.control.tasks import parse_task, step_kinds
from plc_ctrl.reader import ConfigError
from tests.conftest import config_path, lockstep

SHIPPED_KINDS = ["reconfigure", "move_joint", "reach", "rotate_joint", "screw", "stiffness", "wait",
                 "set_estimate", "locate"]


@dataclass(frozen=True)
class Pause:
    KIND: ClassVar[str] = "pause"
    duration_s: float
    where: str = ""


class PauseExecutor(Executor):
    state = "PAUSE"

    def start(self, now_s: float) -> None:
        self.start_s = now_s
        self.robot.event("goal_started", where=self.where, kind="pause")

    def tick(self, now_s: float) -> None:
        if now_s - self.start_s >= self.goal.duration_s:
            self.finish()


def _pause_kind(**changes: Any) -> GoalKind:
    kind = GoalKind(name="pause", goal=Pause, read=lambda s, cfg, where: Pause(s.number("seconds", lo=0, hi=10), where),
                    dry_run=lambda dry, goal: StepPlan(goal.where, "pause"), executor=PauseExecutor, phases=(),
                    plan_time_s=lambda goal, plan, move_times: goal.duration_s,
                    example=lambda cfg, chain: {"seconds": 0.2}, rank=75, doc="stand still, said as a pause")
    return dataclasses.replace(kind, **changes)


@pytest.fixture
def plug_in(monkeypatch):
    """Register kinds for one test only: the registry as it was afterwards."""
    kinds()
    monkeypatch.setattr(registry, "KINDS", dict(registry.KINDS))
    monkeypatch.setattr(registry, "_BY_TYPE", dict(registry._BY_TYPE))
    return register


def test_the_shipped_kinds_in_the_task_formats_order():
    assert list(kinds()) == SHIPPED_KINDS == step_kinds()
    assert kind_of(Wait(1.0)).name == "wait"


def test_the_machines_states_are_the_kinds_executors_with_their_phases():
    want = {k.executor.state: list(k.phases) for k in kinds().values()}
    assert goal_states() == want
    executing = next(s for s in states.robot_states() if isinstance(s, dict) and s["name"] == "EXECUTING")
    names = {c if isinstance(c, str) else c["name"] for c in executing["children"]}
    assert names == set(want) and "RECONFIGURE" in names and "WAIT" in names


@pytest.mark.parametrize("part", ["goal", "read", "dry_run", "executor", "phases", "plan_time_s", "example", "rank"])
def test_a_kind_that_lacks_a_part_is_refused_naming_the_kind_and_the_part(plug_in, part):
    with pytest.raises(GoalKindError, match=rf"^goal kind 'pause': no {part} "):
        plug_in(_pause_kind(**{part: None}))
    assert "pause" not in registry.KINDS


def test_a_kind_whose_parts_disagree_is_refused(plug_in):
    with pytest.raises(GoalKindError, match="its dataclass Wait must say KIND = 'pause'"):
        plug_in(_pause_kind(goal=Wait))
    stateless = type("Stateless", (Executor,), {"state": "pause"})
    with pytest.raises(GoalKindError, match="executor Stateless has no state"):
        plug_in(_pause_kind(executor=stateless))
    with pytest.raises(GoalKindError, match=r"state WAIT has phases \[\] for 'wait', not \['SETTLE'\]"):
        plug_in(_pause_kind(executor=type("W", (PauseExecutor,), {"state": "WAIT"}), phases=("SETTLE",)))
    plug_in(_pause_kind())
    with pytest.raises(GoalKindError, match="goal kind 'pause' is registered twice"):
        plug_in(_pause_kind(doc="another"))


def test_every_kinds_example_reads_and_dry_runs_on_a_shipped_robot():
    cfg = load_config(config_path("five_unit_arm.yaml"))
    chain = cfg.chains[0]
    for name, kind in kinds().items():
        if name in ("screw", "locate"):  # (need a screw on the robot, a measured tip: their own tests)
            continue
        task = parse_task({"name": "example", "steps": [{name: kind.example(cfg, chain)}]}, cfg)
        assert [kind_of(g).name for g in task.goals] == [name]


def test_a_kind_added_from_outside_reads_dry_runs_and_runs_as_its_own_state(plug_in):
    plug_in(_pause_kind())
    cfg = load_config(config_path("five_unit_arm.yaml"))
    assert step_kinds()[-3:] == ["pause", "set_estimate", "locate"]  # (its rank: 75)
    task = parse_task({"name": "p", "steps": [{"pause": {"seconds": 0.2}}]}, cfg)
    assert task.goals == (Pause(0.2, "steps[0]"),)
    with pytest.raises(ConfigError, match=r"^<task>: steps\[0\]\.pause\.seconds: must be in \[0, 10\], got 99$"):
        parse_task({"name": "p", "steps": [{"pause": {"seconds": 99}}]}, cfg)
    seen = set()
    r, session, _ = lockstep(cfg, task.goals, hooks=[lambda s, now_s, frames: seen.add(s.controller.state)])
    assert r["state"] == "STOPPED" and r["goals_done"] == 1
    assert "EXECUTING_PAUSE" in seen
