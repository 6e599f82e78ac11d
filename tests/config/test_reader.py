"""The shared reader: the hardened YAML loader and the strict Reader, one error line each."""

from __future__ import annotations

import math

import pytest
import yaml

from plc_ctrl import config as config_mod
from plc_ctrl.config import ConfigError, load_config, parse_config
from plc_ctrl.reader import (MAX_ALIAS_NODES, MAX_BYTES, MAX_DEPTH, MAX_MESSAGE, Reader, argument_problem, describe,
                             load_yaml, one_line, parse_yaml)

from tests.conftest import CONFIG_DIR, config_path


def error_of_text(tmp_path, text: str | bytes, name: str = "x.yaml") -> str:
    p = tmp_path / name
    p.write_bytes(text if isinstance(text, bytes) else text.encode())
    with pytest.raises(ConfigError) as e:
        load_yaml(p)
    msg = str(e.value)
    assert "\n" not in msg and len(msg) <= MAX_MESSAGE, msg
    assert msg.startswith(str(p) + ": "), msg
    return msg.split(": ", 1)[1]


def test_every_shipped_yaml_loads_as_plain_safe_load():
    files = sorted(CONFIG_DIR.rglob("*.yaml"))
    assert len(files) >= 12
    for f in files:
        assert load_yaml(f) == yaml.safe_load(f.read_text()), f


def test_duplicate_keys_are_refused_with_both_lines(tmp_path):
    assert error_of_text(tmp_path, "name: a\nbus: {}\nname: b\n") == "line 3, column 1: duplicate key 'name' (first on line 1)"
    assert "duplicate key 'k'" in error_of_text(tmp_path, "a: {k: 1, k: 2}\n")


def test_merge_keys_may_still_be_overridden(tmp_path):
    p = tmp_path / "m.yaml"
    p.write_text("base: &b {k: 1, j: 2}\nother: {<<: *b, k: 3}\n")
    assert load_yaml(p) == {"base": {"k": 1, "j": 2}, "other": {"k": 3, "j": 2}}


def test_alias_bomb_is_refused_fast_and_never_built(tmp_path):
    lines = ["a: &a [x, x, x, x, x, x, x, x, x]"]
    for i in range(1, 10):
        prev, cur = chr(96 + i), chr(97 + i)
        lines.append(f"{cur}: &{cur} [" + ", ".join([f"*{prev}"] * 9) + "]")
    msg = error_of_text(tmp_path, "\n".join(lines) + "\n")
    assert f"aliases expand to more than {MAX_ALIAS_NODES} nodes" in msg


def test_alias_inside_its_own_node_is_refused(tmp_path):
    assert "alias *a is inside the node it names" in error_of_text(tmp_path, "a: &a [1, *a]\n")


def test_deep_nesting_is_refused(tmp_path):
    assert f"nested deeper than {MAX_DEPTH} levels" in error_of_text(tmp_path, "a: " + "[" * 100 + "]" * 100 + "\n")
    msg = error_of_text(tmp_path, "a: " + "[" * 5000 + "]" * 5000 + "\n")  # libyaml's own cap may answer first
    assert "nest" in msg


def test_file_size_cap(tmp_path):
    assert error_of_text(tmp_path, "#" * (MAX_BYTES + 1)) == "larger than 1024 KiB: refused"
    p = tmp_path / "ok.yaml"
    p.write_text("a: 1\n" + "#" * (MAX_BYTES - 10) + "\n")
    assert load_yaml(p) == {"a": 1}


def test_bytes_that_are_not_utf8_name_the_line(tmp_path):
    assert error_of_text(tmp_path, b"name: a\nchains: \xff\xfe\n") == "line 2, column 9: not UTF-8 text (byte 0xff)"


def test_control_characters_and_unsafe_tags_are_refused(tmp_path):
    assert "unacceptable character #x0007" in error_of_text(tmp_path, "a: \x07\n")
    assert "could not determine a constructor" in error_of_text(tmp_path, "a: !!python/object/apply:os.system [ls]\n")


def test_integers_that_do_not_fit_a_float_are_refused_at_the_line(tmp_path):
    assert error_of_text(tmp_path, "a: 1\nb: " + "9" * 400 + "\n") == (
        "line 2, column 4: integer too large (400 characters): numbers must fit a 64-bit float")
    assert "integer too large (5000 characters)" in error_of_text(tmp_path, "a: " + "1" * 5000 + "\n")


def test_bad_timestamp_is_one_line(tmp_path):
    assert error_of_text(tmp_path, "a: 2020-13-45\n") == "line 1, column 4: cannot read this value: month must be in 1..12"


def test_exponent_floats_are_numbers_as_in_yaml_1_2():
    assert parse_yaml("a: 1e3\nb: 1.5e-3\nc: -2E+2\nd: .5e1\ne: '1e3'\nf: 1.0\n") == {
        "a": 1000.0, "b": 0.0015, "c": -200.0, "d": 5.0, "e": "1e3", "f": 1.0}


def test_yaml_syntax_errors_are_one_line(tmp_path):
    assert error_of_text(tmp_path, "a: [\n").startswith("line 2, column 1: not valid YAML")
    assert "not valid YAML" in error_of_text(tmp_path, "a: 1\n---\nb: 2\n")
    assert error_of_text(tmp_path, "a: *nope\n").startswith("line 1, column 4: not valid YAML: found undefined alias")


def test_missing_file_and_what_is_not_a_regular_file(tmp_path):
    """Only a regular file is read, and nothing else is waited on: a FIFO nobody writes to is
    refused at once (it held plcd's dry-run lock for good)."""
    import os

    with pytest.raises(ConfigError, match="nope.yaml: cannot read: No such file"):
        load_yaml(tmp_path / "nope.yaml")
    with pytest.raises(ConfigError, match=r"not a regular file \(a directory\): only a file is read"):
        load_yaml(tmp_path)
    os.mkfifo(tmp_path / "fifo.yaml")
    with pytest.raises(ConfigError, match=r"fifo.yaml: not a regular file \(a FIFO\): only a file is read"):
        load_yaml(tmp_path / "fifo.yaml")
    with pytest.raises(ConfigError, match=r"not a regular file \(a character device\)"):
        load_yaml("/dev/zero")
    big = tmp_path / "big.yaml"
    big.write_bytes(b"#" * (2 << 20))
    with pytest.raises(ConfigError, match="big.yaml"):
        load_yaml(big)  # read no further than the cap


# -- the Reader ------------------------------------------------------------------------------


def reader_error(data, call) -> str:
    with pytest.raises(ConfigError) as e:
        call(Reader("f.yaml", "top", data))
    msg = str(e.value)
    assert "\n" not in msg and len(msg) <= MAX_MESSAGE, msg
    return msg


def test_number_checks_finite_normal_and_range():
    assert reader_error({"x": math.nan}, lambda r: r.number("x")) == "f.yaml: top.x: must be finite, got nan"
    assert reader_error({"x": -math.inf}, lambda r: r.number("x")) == "f.yaml: top.x: must be finite, got -inf"
    assert "no denormals), got 4.94066e-324" in reader_error({"x": 5e-324}, lambda r: r.number("x", lo=0))
    assert reader_error({"x": 10**400}, lambda r: r.number("x")) == (
        "f.yaml: top.x: must be a number that fits a 64-bit float, got number (an integer of about 401 digits)")
    assert reader_error({"x": 3}, lambda r: r.number("x", lo=0, lo_open=True, hi=2)) == (
        "f.yaml: top.x: must be in (0, 2], got 3")
    assert reader_error({"x": True}, lambda r: r.number("x")) == "f.yaml: top.x: must be a number, got boolean True"
    assert Reader("f", "", {"x": 2}).number("x", lo=0) == 2.0


def test_integer_shortens_huge_values():
    msg = reader_error({"n": 2**300}, lambda r: r.integer("n", lo=1, hi=127))
    assert msg == "f.yaml: top.n: must be in [1, 127], got (an integer of about 91 digits)"


def test_vectors_name_the_element():
    assert reader_error({"v": [0, math.nan, 0]}, lambda r: r.vec3("v")) == "f.yaml: top.v[1]: must be finite, got nan"
    assert reader_error({"v": [0, 0]}, lambda r: r.vec3("v")) == "f.yaml: top.v: must be three numbers [x, y, z], got [0, 0]"
    assert reader_error({"v": [0, 0, 2e6]}, lambda r: r.vec3("v")) == (
        "f.yaml: top.v[2]: must be in [-1e+06, 1e+06], got 2e+06")
    assert Reader("f", "", {"v": [1, 2, 3]}).vec3("v") == (1.0, 2.0, 3.0)


def test_bad_values_are_shortened_and_escaped():
    msg = reader_error({"s": 5}, lambda r: r.string("s"))
    assert msg == "f.yaml: top.s: must be a non-empty string, got number 5"
    msg = reader_error({"x": "a\x00b" * 100_000}, lambda r: r.number("x"))
    assert msg.startswith("f.yaml: top.x: must be a number, got string 'a\\x00ba\\x00b")
    assert "(300000 chars)" in msg
    msg = reader_error({"x": [[1] * 100_000]}, lambda r: r.string("x"))
    assert msg == "f.yaml: top.x: must be a non-empty string, got a list of 1 items"
    loop: list = []
    loop.append(loop)  # a cycle, as an API payload could hold: described without walking it whole
    assert "must be a non-empty string" in reader_error({"x": loop}, lambda r: r.string("x"))
    assert "unknown key 'kkkkkkkk" in reader_error({"k" * 10_000: 1}, lambda r: r.finish())


def test_names_are_short_and_printable():
    assert "must be a name of at most 64 printable" in reader_error({"n": "a\nb"}, lambda r: r.name("n"))
    assert "must be a name" in reader_error({"n": "x" * 65}, lambda r: r.name("n"))
    assert Reader("f", "", {"n": "left finger"}).name("n") == "left finger"


def test_choice_and_children():
    r = Reader("f", "", {"kind": "melt", "items": [{"a": 1}, {"a": 2}]})
    with pytest.raises(ConfigError, match=r"^f: kind: unknown fault 'melt' \(known: drop, delay\)$"):
        r.choice("kind", ("drop", "delay"), what="fault")
    assert [c.path for c in r.children("items")] == ["items[0]", "items[1]"]
    assert [c.integer("a") for c in r.children("items")] == [1, 2]


def test_config_error_is_always_one_short_line():
    e = ConfigError("a\nb" + "x" * 1000)
    assert str(e).startswith("a\\nb") and len(str(e)) == MAX_MESSAGE and str(e).endswith("…")
    assert one_line("ok") == "ok"


def test_long_file_names_keep_their_tail():
    with pytest.raises(ConfigError) as e:
        Reader("/" + "d" * 500 + "/robot.yaml", "", {}).string("name")
    assert str(e.value).endswith("/robot.yaml: name: missing required key")
    assert len(str(e.value)) <= MAX_MESSAGE


def test_describe():
    assert describe(None) == "nothing" and describe({}) == "a mapping" and describe(2.5) == "number 2.5"


def test_argument_problem():
    assert argument_problem("--x", None, lo=0) is None
    assert argument_problem("--x", 1.0, lo=0, lo_open=True) is None
    assert argument_problem("--x", 0.0, lo=0, lo_open=True) == "--x: must be greater than 0, got 0"
    assert argument_problem("--x", math.nan) == "--x: must be finite, got nan"


def test_the_old_private_name_still_works():
    assert config_mod._Reader is Reader
    from plc_ctrl.reader import ConfigError as reader_error_class

    assert ConfigError is reader_error_class


# -- physical bounds in the config -------------------------------------------------------------


def base() -> dict:
    return yaml.safe_load(config_path("five_unit_arm.yaml").read_text())


def config_error(d) -> str:
    with pytest.raises(ConfigError) as e:
        parse_config(d, "robot.yaml")
    return str(e.value)


@pytest.mark.parametrize("where, value, error", [
    (("tendon_groups", 0, "max_accel_mm_s2"), 5e-324, "tendon_groups[0].max_accel_mm_s2: must be 0 or at least"),
    (("tendon_groups", 0, "max_accel_mm_s2"), 1e-3, "tendon_groups[0].max_accel_mm_s2: must be in [1, 1e+06], got 0.001"),
    (("tendon_groups", 0, "max_jerk_mm_s3"), 1e300, "tendon_groups[0].max_jerk_mm_s3: must be in [1, 1e+08]"),
    (("tendon_groups", 0, "max_speed_mm_s"), 1e-9, "tendon_groups[0].max_speed_mm_s: must be in [0.01, 66.666]"),
    (("shaft", "max_accel_deg_s2"), 1e-300, "shaft.max_accel_deg_s2: must be in [1, 1e+06], got 1e-300"),
    (("shaft", "max_jerk_deg_s3"), math.inf, "shaft.max_jerk_deg_s3: must be finite, got inf"),
    (("tool_mm",), [math.nan, 0, 0], "chains[0].tool_mm[0]: must be finite, got nan"),
    (("tool_mm",), [10**400, 0, 0], "chains[0].tool_mm[0]: must be a number that fits a 64-bit float"),
    (("tool_mm",), [1e308, 0, 0], "chains[0].tool_mm[0]: must be in [-10000, 10000], got 1e+308"),
    (("initial_q_deg",), [math.nan, 0, 0, 0, 0], "chains[0].initial_q_deg[0]: must be finite, got nan"),
    (("initial_q_deg",), [1e308, 0, 0, 0, 0], "chains[0].initial_q_deg[0]: must be in [-360, 360], got 1e+308"),
    (("initial_q_deg",), [0, 0], "chains[0].initial_q_deg: must be 5 numbers, one per joint, got [0, 0]"),
    (("units",), [{}] * 1001, "chains[0].units: must list at most 1000 units, got 1001"),
    (("name",), "arm\n", "chains[0].name: must be a name of at most 64 printable characters"),
])
def test_physical_bounds(where, value, error):
    d = base()
    node = d["chains"][0]
    for k in where[:-1]:
        node = node[k]
    node[where[-1]] = value
    msg = config_error(d)
    assert msg.startswith("robot.yaml: chains[0].") and error in msg, msg
    assert len(msg) <= MAX_MESSAGE


def test_shipped_configs_are_well_inside_the_bounds():
    for f in sorted(CONFIG_DIR.glob("*.yaml")):
        assert load_config(f).chains


def test_text_from_a_caller_with_lone_surrogates_is_refused():
    with pytest.raises(ConfigError, match=r"^api: line 2, column 4: not valid text: a lone surrogate '\\ud800'$"):
        parse_yaml("a: 1\nb: \ud800\n", "api")


def test_the_highest_accepted_tendon_speed_is_one_the_nodes_accept():
    # 66.667 mm/s passed the reader, but 1.5 × 66.667 goes to the node as 100.001 > its 100 mm/s
    from plc_ctrl.control.goals import MoveJoint

    from tests.conftest import lockstep

    d = base()
    for g in d["chains"][0]["tendon_groups"]:
        g.update(max_speed_mm_s=66.666, max_accel_mm_s2=1e6, max_jerk_mm_s3=1e8)
    with pytest.raises(ConfigError, match=r"max_speed_mm_s: must be in \[0.01, 66.666\], got 66.667"):
        parse_config({**d, "chains": [{**d["chains"][0], "tendon_groups": [
            {**d["chains"][0]["tendon_groups"][0], "max_speed_mm_s": 66.667}, *d["chains"][0]["tendon_groups"][1:]]}]})
    cfg = parse_config(d, "robot.yaml")
    result, _, _ = lockstep(cfg, [MoveJoint("arm", 5, cfg.chains[0].tooth_rad)])
    assert result["state"] == "STOPPED" and result["fault"] is None
    assert result["q_deg_true"][4] == pytest.approx(36.0)
