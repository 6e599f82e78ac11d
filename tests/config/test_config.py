"""Strict config validation: every kind of error names the file and the key path."""

from __future__ import annotations

import math

import pytest
import yaml

from plc_ctrl.config import ConfigError, load_config, parse_config

from tests.conftest import SHIPPED_CONFIGS, config_path


def base() -> dict:
    return yaml.safe_load(config_path("five_unit_arm.yaml").read_text())


def error_of(data, path="robot.yaml") -> str:
    with pytest.raises(ConfigError) as e:
        parse_config(data, path)
    return str(e.value)


@pytest.mark.parametrize("name", SHIPPED_CONFIGS)
def test_shipped_configs_load(name):
    cfg = load_config(config_path(name))
    assert cfg.chains
    for c in cfg.chains:
        assert sorted(j for g in c.groups for j in g.joints) == list(range(1, c.n_joints + 1))


def test_shipped_config_contents():
    arm = load_config(config_path("five_unit_arm.yaml")).chain(None)
    assert arm.n_joints == 5 and arm.teeth == 10
    assert {u.length_mm for u in arm.units} == {30.0}
    assert {round(math.degrees(u.beta_rad), 9) for u in arm.units} == {30.0}
    assert [g.joints for g in arm.groups] == [(1,), (2,), (3,), (4,), (5,)]
    u = arm.units[0]
    assert (u.spine_outer_diameter_mm, u.spine_inner_diameter_mm) == (8.0, 2.0)
    assert 100 <= u.youngs_modulus_mpa <= 130
    grip = load_config(config_path("gripper.yaml"))
    assert [c.name for c in grip.chains] == ["left", "right"]
    assert all(c.n_joints == 3 and len(c.groups) == 3 for c in grip.chains)
    assert grip.chains[0].shaft.node_id != grip.chains[1].shaft.node_id
    pipe = load_config(config_path("pipe_robot.yaml")).chain("pipe")
    assert pipe.n_joints == 16
    assert [(g.name, g.joints) for g in pipe.groups] == [
        ("rear", tuple(range(1, 14))), ("j14", (14,)), ("j15", (15,)), ("j16", (16,))]
    assert load_config(config_path("pipe_robot.yaml")).control_rate_hz == 500


def test_unknown_key_top_level():
    d = base()
    d["contrl_rate_hz"] = 5
    assert error_of(d).startswith("robot.yaml: (top level): unknown key 'contrl_rate_hz'")


def test_unknown_key_nested():
    d = base()
    d["chains"][0]["shaft"]["max_sped_deg_s"] = 1
    assert error_of(d).startswith("robot.yaml: chains[0].shaft: unknown key 'max_sped_deg_s'")


def test_unknown_key_in_unit():
    d = base()
    d["chains"][0]["units"][3] = {"bogus": 1}
    assert error_of(d).startswith("robot.yaml: chains[0].units[3]: unknown key 'bogus'")


def test_wrong_type():
    d = base()
    d["control_rate_hz"] = "fast"
    assert error_of(d) == "robot.yaml: control_rate_hz: must be a number, got string 'fast'"
    d = base()
    d["chains"][0]["tendon_groups"][1]["node_id"] = 2.5
    assert error_of(d) == "robot.yaml: chains[0].tendon_groups[1].node_id: must be an integer, got number 2.5"
    d = base()
    d["chains"] = {"arm": 1}
    assert error_of(d) == "robot.yaml: chains: must be a list, got a mapping"


def test_out_of_range():
    d = base()
    d["chains"][0]["units"][3] = {"beta_deg": 120}
    assert error_of(d) == "robot.yaml: chains[0].units[3].beta_deg: must be in [0, 90), got 120"
    d = base()
    d["chains"][0]["tendon_groups"][0]["max_tension_n"] = -1
    assert "chains[0].tendon_groups[0].max_tension_n: must be in (0, 300], got -1" in error_of(d)


def test_missing_key():
    d = base()
    del d["chains"][0]["shaft"]["node_id"]
    assert error_of(d) == "robot.yaml: chains[0].shaft.node_id: missing required key"


def test_joint_in_two_groups():
    d = base()
    d["chains"][0]["tendon_groups"][1]["joints"] = [1]
    assert error_of(d) == ("robot.yaml: chains[0].tendon_groups[1].joints: "
                           "joint 1 is already served by tendon group 'j1'")


def test_group_names_missing_joint():
    d = base()
    d["chains"][0]["tendon_groups"][4]["joints"] = [6]
    assert error_of(d) == ("robot.yaml: chains[0].tendon_groups[4].joints[0]: "
                           "names joint 6, but chain 'arm' has joints 1..5")


def test_joint_without_group():
    d = base()
    del d["chains"][0]["tendon_groups"][4]
    assert error_of(d) == "robot.yaml: chains[0].tendon_groups: joints [5] are served by no tendon group"


def test_two_nodes_on_one_id():
    d = base()
    d["chains"][0]["shaft"]["node_id"] = 3
    assert error_of(d) == ("robot.yaml: chains[0].shaft.node_id: "
                           "node id 3 is already used by chains[0].tendon_groups[2].node_id")


def test_two_nodes_on_one_id_across_chains():
    d = yaml.safe_load(config_path("gripper.yaml").read_text())
    d["chains"][1]["tendon_groups"][0]["node_id"] = 1
    assert error_of(d) == ("robot.yaml: chains[1].tendon_groups[0].node_id: "
                           "node id 1 is already used by chains[0].tendon_groups[0].node_id")


def test_inconsistent_tendon_positions():
    d = base()
    d["chains"][0]["tendon_groups"][0]["locked_position_mm"] = 6.0  # 80 N > 60 N max
    assert error_of(d) == ("robot.yaml: chains[0].tendon_groups[0].locked_position_mm: "
                           "gives 80 N of tension, above max_tension_n 60")


def test_initial_angle_off_tooth():
    d = base()
    d["chains"][0]["initial_q_deg"] = [0, 0, 10, 0, 0]
    assert error_of(d) == "robot.yaml: chains[0].initial_q_deg[2]: must be a multiple of 36° (a tooth), got 10"


def test_bad_yaml_names_line(tmp_path):
    p = tmp_path / "broken.yaml"
    p.write_text("name: x\nchains: [\n")
    with pytest.raises(ConfigError) as e:
        load_config(p)
    assert str(e.value).startswith(f"{p}: line ")
    assert "not valid YAML" in str(e.value)


def test_missing_file(tmp_path):
    with pytest.raises(ConfigError) as e:
        load_config(tmp_path / "nope.yaml")
    assert "nope.yaml: cannot read" in str(e.value)


def test_config_is_frozen():
    cfg = load_config(config_path("five_unit_arm.yaml"))
    with pytest.raises(AttributeError):
        cfg.control_rate_hz = 1  # type: ignore[misc]


def test_chain_lookup_errors():
    grip = load_config(config_path("gripper.yaml"))
    with pytest.raises(ConfigError, match=r"has 2 chains \(left, right\): name one with --chain"):
        grip.chain(None)
    with pytest.raises(ConfigError, match=r"no chain named 'middle' \(chains: left, right\)"):
        grip.chain("middle")


def test_loader_refuses_a_config_over_the_bus_budget(tmp_path):
    d = yaml.safe_load(config_path("gripper.yaml").read_text())
    d["control_rate_hz"] = 500
    d["bus"]["status_rate_hz"] = 500
    p = tmp_path / "hot_gripper.yaml"
    p.write_text(yaml.safe_dump(d))
    with pytest.raises(ConfigError) as e:
        load_config(p)
    assert str(e.value).startswith(f"{p}: bus: over budget: ")
    assert "(limit 50 %)" in str(e.value)
    load_config(p, check_budget=False)  # plc busload still reads it, to show why


@pytest.mark.parametrize("name", SHIPPED_CONFIGS)
def test_shipped_configs_run_at_250_hz_or_more(name):
    cfg = load_config(config_path(name))
    assert cfg.control_rate_hz >= 250
    if cfg.name == "pipe_robot":
        assert cfg.control_rate_hz >= 500


def test_material_must_be_uniform_along_a_chain():
    d = base()
    d["chains"][0]["units"][1] = {"youngs_modulus_mpa": 1000}
    assert error_of(d) == ("robot.yaml: chains[0].units: youngs_modulus_mpa must be the same for every unit of "
                           "a chain (set it in unit_defaults), got 100, 1000")
