"""Property-based fuzzing in the suite: the strategies and properties of tools/fuzz.py, briefly.

Mutated configs, tasks (every step kind, ``load:`` on any), scenarios and YAML bytes go through
the loaders; accepted tasks run on the simulator for a few seconds; random CAN frames go into
Controller.step while a move runs. Every input is accepted or refused with one line
(ConfigError, <= 300 characters, naming the input; a task's also its key path); nothing else
escapes; the Controller never faults with "internal error". A fixed seed per target keeps the
suite reproducible; long random runs: ``python tools/fuzz.py --examples 20000``.
"""

from __future__ import annotations

import pytest
from hypothesis import strategies as st

from plc_ctrl.config import ConfigError

from tests.conftest import load_tool

fuzz = load_tool("fuzz")

# examples per target: a few seconds each on this machine
BUDGET = {"yaml": 200, "config": 150, "task": 250, "task_run": 20, "scenario": 120, "frames": 25}


@pytest.mark.slow
@pytest.mark.parametrize("target", sorted(BUDGET))
def test_fuzz_target_accepts_or_refuses_in_one_line(target):
    r = fuzz.run_target(target, BUDGET[target], seed_value=11)
    assert r["failure"] is None, r["failure"]
    assert r["examples"] == BUDGET[target]
    assert r["accepted"] > 0  # the strategies reach past the first check…
    if target != "frames":
        assert r["refused"] > 0  # …and hit the checks too


def test_a_failing_property_is_reported_with_its_example():
    fuzz.TARGETS["_broken"] = (st.tuples(st.integers(0, 10)), lambda tally, x: 1 // (x - 7))
    try:
        r = fuzz.run_target("_broken", 50, seed_value=1)
    finally:
        del fuzz.TARGETS["_broken"]
    assert r["failure"].startswith("ZeroDivisionError")


def test_a_refusal_must_be_one_line_naming_the_input():
    fuzz.check_refusal(ConfigError("fuzz.yaml: a: bad"))
    with pytest.raises(AssertionError, match="does not name"):
        fuzz.check_refusal(ConfigError("other.yaml: a: bad"))
    long_error = ConfigError("fuzz.yaml: x")
    long_error.args = ("fuzz.yaml: " + "x" * 400,)  # as if a message skipped the one-line rule
    with pytest.raises(AssertionError, match="error of 411 characters"):
        fuzz.check_refusal(long_error)


def test_fuzz_cli_prints_json(capsys):
    import json

    assert fuzz.main(["--examples", "5", "--target", "task", "--seed", "3"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["targets"]["task"]["examples"] == 5 and out["targets"]["task"]["failure"] is None
    assert fuzz.main(["--examples", "0"]) == 2


@pytest.mark.parametrize("q_deg", [10**400, 2**63, 1e300])
def test_task_data_angles_out_of_any_range_are_refused(q_deg):
    from plc_ctrl.config import load_config
    from plc_ctrl.control.tasks import parse_task

    from tests.conftest import config_path

    cfg = load_config(config_path("five_unit_arm.yaml"))
    with pytest.raises(ConfigError, match=r"^t.yaml: steps\[0\].move_joint.q_deg: must be"):
        parse_task({"name": "x", "steps": [{"move_joint": {"joint": 1, "q_deg": q_deg}}]}, cfg, "t.yaml")


def test_a_task_refusal_must_name_a_key_path():
    fuzz.check_task_refusal(ConfigError("fuzz.yaml: steps[2].stiffness.groups[0]: no such group"))
    fuzz.check_task_refusal(ConfigError("fuzz.yaml: (top level): must be a mapping, got nothing"))
    with pytest.raises(AssertionError, match="no key path"):
        fuzz.check_task_refusal(ConfigError("fuzz.yaml: something is wrong somewhere"))


@pytest.mark.slow
def test_task_strategy_draws_every_step_kind_and_load_form():
    from hypothesis import HealthCheck, given, settings

    from plc_ctrl.control.tasks import step_kinds

    seen: set[str] = set()
    loads: set[str] = set()

    # derandomized: a coverage check over random draws must not depend on the run's luck (150 random
    # examples once drew no set_estimate step)
    @settings(max_examples=150, deadline=None, database=None, derandomize=True,
              suppress_health_check=list(HealthCheck))
    @given(fuzz.configs.flatmap(lambda c: fuzz.task_data(c, hostile=False)))
    def draw(data):
        for step in data["steps"]:
            (kind, body), = step.items()
            seen.add(kind)
            if body and "load" in body:
                loads.add("mapping" if isinstance(body["load"], dict) else repr(body["load"]))

    draw()
    assert seen == set(step_kinds())
    assert loads == {"mapping", "None", "'none'"}
