"""Bad command-line numbers, bad scenario values and non-finite JSON: one line, exit 2, no NaN."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from plc_ctrl.commands import cli

from plc_ctrl.shell import daemon
from plc_ctrl.config import ConfigError, load_config
from plc_ctrl.jsonout import dumps, finite
from plc_ctrl.sim.scenario import check_scenario, parse_scenario

from tests.conftest import config_path

ARM = str(config_path("five_unit_arm.yaml"))
BENCH = str(config_path("bench_single_unit.yaml"))


def strict_json(text: str):
    def refuse(token):
        raise AssertionError(f"{token} in JSON output")

    return json.loads(text, parse_constant=refuse)


def one_error_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    return err[0]


# -- jsonout ---------------------------------------------------------------------------------


def test_dumps_turns_non_finite_numbers_into_null_with_a_reason():
    out = strict_json(dumps({"a": math.nan, "b": [1.0, math.inf], "c": np.float64(-np.inf), "d": np.int64(3),
                             "e": np.array([0.5, np.nan])}, reasons={"a": "the joint never opened"}))
    assert out == {"a": None, "b": [1.0, None], "c": None, "d": 3, "e": [0.5, None],
                   "null_reasons": {"a": "the joint never opened", "b[1]": "+infinite", "c": "-infinite",
                                    "e[1]": "not a number"}}


def test_dumps_leaves_finite_data_alone():
    data = {"x": [1, 2.5, None, True, "s"], "y": {"z": 0.0}}
    assert dumps(data) == json.dumps(data)
    assert finite([math.nan]) == ([None], {"[0]": "not a number"})


# -- plcd arguments --------------------------------------------------------------------------


@pytest.mark.parametrize("args, error", [
    (["--duration-s", "0"], "plcd: --duration-s: must be greater than 0, got 0"),
    (["--duration-s", "-1"], "plcd: --duration-s: must be greater than 0, got -1"),
    (["--duration-s", "nan"], "plcd: --duration-s: must be finite, got nan"),
    (["--max-sim-s", "inf"], "plcd: --max-sim-s: must be finite, got inf"),
    (["--max-sim-s", "-5"], "plcd: --max-sim-s: must be greater than 0, got -5"),
])
def test_plcd_refuses_bad_durations(capsys, args, error):
    assert daemon.main(["--config", ARM, "--sim", *args]) == 2
    assert one_error_line(capsys) == error


def test_plcd_state_dir_naming_a_file(tmp_path, capsys):
    f = tmp_path / "state"
    f.write_text("not a directory")
    assert daemon.main(["--config", ARM, "--sim", "--duration-s", "1", "--state-dir", str(f)]) == 2
    assert one_error_line(capsys) == f"plcd: --state-dir {f}: is a file, not a directory"
    assert daemon.main(["--config", ARM, "--sim", "--duration-s", "1", "--state-dir", str(f / "sub")]) == 2
    assert one_error_line(capsys) == f"plcd: --state-dir {f / 'sub'}: cannot create the directory: Not a directory"
    assert f.read_text() == "not a directory"


def test_plcd_json_result_is_strict_json(tmp_path, capsys):
    task = tmp_path / "t.yaml"
    task.write_text("name: pause\nsteps:\n  - wait: {seconds: 0.05}\n")
    assert daemon.main(["--config", ARM, "--sim", "--run", str(task), "--json", "--max-sim-s", "30"]) == 0
    out = strict_json(capsys.readouterr().out)
    assert out["state"] == "STOPPED" and out["task"] == "pause"


# -- plc experiment bench-push ---------------------------------------------------------------


@pytest.mark.parametrize("args, error", [
    (["--curve-points", "-3"], "--curve-points: must be in [0, 1e+06], got -3"),
    (["--max-deflection-mm", "nan"], "--max-deflection-mm: must be finite, got nan"),
    (["--max-deflection-mm", "1e9"], "--max-deflection-mm: must be in (0, 100], got 1e+09"),
    (["--height-mm", "0"], "--height-mm: must be in (0, 1000], got 0"),
    (["--joint-friction-nmm", "-1"], "--joint-friction-nmm: must be in [0, 10000], got -1"),
    (["--tension-n", "200"], "--tension-n: tensions must be >= 0 and at most max_tension_n (60 N, group j1 in"),
    (["--tension-n", "30", "nan"], "--tension-n: tensions must be >= 0 and at most max_tension_n"),
])
def test_bench_push_refuses_bad_numbers(capsys, args, error):
    assert cli.main(["experiment", "bench-push", "--config", BENCH, *args]) == 2
    line = one_error_line(capsys)
    assert line.startswith("plc experiment bench-push: " + error), line


def test_bench_push_without_separation_prints_no_nan(capsys):
    # at 60 N a 1 mm push never opens the joint: there is no separation force, no loosened slope
    assert cli.main(["experiment", "bench-push", "--config", BENCH, "--tension-n", "60",
                     "--max-deflection-mm", "1", "--json", "--curve-points", "3"]) == 0
    out = strict_json(capsys.readouterr().out)
    assert out["separation_force_n"] is None and out["loosening_stiffness_n_per_mm"] is None
    assert out["firmed_stiffness_n_per_mm"] == pytest.approx(15.0, abs=0.5)
    assert out["null_reasons"]["separation_force_n"].startswith("the joint did not open within the 1 mm push at 60 N")
    assert cli.main(["experiment", "bench-push", "--config", BENCH, "--tension-n", "60", "40",
                     "--max-deflection-mm", "1"]) == 0
    text = capsys.readouterr().out
    assert "nan" not in text.lower() and "note: the joint did not open within the 1 mm push at 40 N" in text


def test_bench_push_json_of_several_runs_names_each_null(capsys):
    assert cli.main(["experiment", "bench-push", "--config", BENCH, "--tension-n", "30", "60",
                     "--max-deflection-mm", "2", "--json", "--curve-points", "2"]) == 0
    out = strict_json(capsys.readouterr().out)
    assert out["runs"][0]["separation_force_n"] == pytest.approx(18.5, abs=1.0)
    assert set(out["null_reasons"]) == {"runs[1].separation_force_n", "runs[1].loosening_stiffness_n_per_mm"}


def test_busload_json_is_strict(capsys):
    assert cli.main(["busload", "--config", ARM, "--json"]) == 0
    assert strict_json(capsys.readouterr().out)["ok"] is True


# -- scenarios against the robot -------------------------------------------------------------


@pytest.fixture(scope="module")
def arm():
    return load_config(ARM)


def scenario_error(data: dict, cfg) -> str:
    with pytest.raises(ConfigError) as e:
        check_scenario(parse_scenario(data, "s.yaml"), cfg)
    return str(e.value)


@pytest.mark.parametrize("fault, error", [
    ({"kind": "silence", "node": 99}, "s.yaml: bus[0].node: robot 'five_unit_arm' has no node 99 (nodes: 1, 2, 3, 4, 5, 16)"),
    ({"kind": "drop", "node": 7}, "s.yaml: bus[0].node: robot 'five_unit_arm' has no node 7"),
    ({"kind": "drop", "message": "TendonStatus", "node": 9}, "s.yaml: bus[0].node: robot 'five_unit_arm' has no node 9"),
    ({"kind": "delay", "id": [0x101, 0x163], "steps": 1},
     "s.yaml: bus[0].id[1]: 0x163 is TendonSetpoint of node 99, which robot 'five_unit_arm' does not have"),
    ({"kind": "drop", "id": 0x100}, "s.yaml: bus[0].id: 0x100 is no frame of the protocol"),
])
def test_bus_faults_name_nodes_the_robot_has(arm, fault, error):
    msg = scenario_error({"bus": [fault]}, arm)
    assert msg.startswith(error), msg


def test_bus_faults_on_real_nodes_pass(arm):
    check_scenario(parse_scenario({"bus": [{"kind": "silence", "node": 16}, {"kind": "drop", "id": 0},
                                           {"kind": "drop", "message": "Heartbeat"}]}, "s.yaml"), arm)


@pytest.mark.parametrize("load, error", [
    ({"chain": "arm", "force_n": [0, math.nan, 0]}, "s.yaml: loads[0].force_n[1]: must be finite, got nan"),
    ({"chain": "arm", "force_n": [0, 0, math.inf]}, "s.yaml: loads[0].force_n[2]: must be finite, got inf"),
    ({"chain": "arm", "force_n": [0, 0, 10**400]}, "s.yaml: loads[0].force_n[2]: must be a number that fits"),
    ({"chain": "arm", "force_n": [0, 0, 1], "profile": [[math.nan, 1]]}, "s.yaml: loads[0].profile[0][0]: must be finite"),
    ({"chain": "arm", "force_n": [0, 0, 1], "profile": [[0, 1], [math.inf, 1]]}, "s.yaml: loads[0].profile[1][0]: must be finite"),
    ({"chain": "arm", "force_n": [0, 0, 1], "profile": [[0, math.nan]]}, "s.yaml: loads[0].profile[0][1]: must be finite"),
    ({"chain": "arm", "force_n": [0, 0, 1], "profile": [[1, 1], [0.5, 0]]}, "s.yaml: loads[0].profile[1]: times must increase"),
    ({"chain": "arm", "force_n": [0, 0, 1], "profile": [0, 1]}, "s.yaml: loads[0].profile[0]: must be [t_s, scale], got number 0"),
])
def test_load_values_are_finite(load, error):
    with pytest.raises(ConfigError) as e:
        parse_scenario({"loads": [load]}, "s.yaml")
    assert str(e.value).startswith(error), str(e.value)


def test_two_screws_on_one_joint_are_refused(arm):
    screw = {"chain": "arm", "joint": 5}
    assert scenario_error({"screws": [screw, screw]}, arm) == (
        "s.yaml: screws[1].joint: joint 5 of chain 'arm' already has a screw")


def test_plant_fault_values_are_bounded():
    with pytest.raises(ConfigError, match=r"^s.yaml: plant\[0\].value: must be finite, got nan$"):
        parse_scenario({"plant": [{"kind": "sensor_bias", "node": 1, "signal": "tension_n", "value": math.nan}]}, "s.yaml")
    with pytest.raises(ConfigError, match=r"^s.yaml: plant\[0\].start_s: must be in \[0, 1e\+06\], got 1e\+300$"):
        parse_scenario({"plant": [{"kind": "tendon_snap", "group": "j1", "start_s": 1e300}]}, "s.yaml")


def test_plcd_refuses_a_scenario_silencing_a_missing_node(tmp_path, capsys):
    s = tmp_path / "s.yaml"
    s.write_text("bus:\n  - {kind: silence, node: 99, start_s: 1.0}\n")
    assert daemon.main(["--config", ARM, "--sim", "--duration-s", "1", "--scenario", str(s)]) == 2
    assert one_error_line(capsys) == (f"plcd: {s}: bus[0].node: robot 'five_unit_arm' has no node 99 "
                                      f"(nodes: 1, 2, 3, 4, 5, 16)")
