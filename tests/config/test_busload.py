"""Bus budget: worst-case stuffed frame sizes, per-config load, the 50 % limit, the CLI."""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import firmware_protocol as fp
from plc_ctrl import busload
from plc_ctrl.commands import busload as busload_cli
from plc_ctrl.config import ConfigError, load_config

ROOT = Path(__file__).resolve().parents[2]
SHIPPED = sorted((ROOT / "config").glob("*.yaml"))


# ---------------------------------------------------------------------------------------------
# frame size


@pytest.mark.parametrize("dlc, bits", [(0, 55), (1, 65), (2, 75), (3, 85), (4, 95), (5, 105), (6, 115),
                                       (7, 125), (8, 135)])
def test_worst_case_bits_table(dlc, bits):
    assert busload.worst_case_bits(dlc) == bits
    assert busload.worst_case_bits(dlc) == 47 + 8 * dlc + (34 + 8 * dlc - 1) // 4


@pytest.mark.parametrize("bad", [-1, 9, 64, 2.0, True, None])
def test_worst_case_bits_refuses_bad_dlc(bad):
    with pytest.raises(ValueError):
        busload.worst_case_bits(bad)


def _crc15(bits: list[int]) -> list[int]:
    crc = 0
    for b in bits:
        nxt = b ^ ((crc >> 14) & 1)
        crc = (crc << 1) & 0x7FFF
        if nxt:
            crc ^= 0x4599
    return [(crc >> (14 - i)) & 1 for i in range(15)]


def _wire_bits(can_id: int, data: bytes) -> int:
    """Actual length on the wire of a classical standard data frame, stuffing included."""
    head = [0] + [(can_id >> (10 - i)) & 1 for i in range(11)] + [0, 0, 0]  # SOF, id, RTR, IDE, r0
    head += [(len(data) >> (3 - i)) & 1 for i in range(4)]
    for byte in data:
        head += [(byte >> (7 - i)) & 1 for i in range(8)]
    stuffed_region = head + _crc15(head)
    n, run, last = 0, 0, None
    for b in stuffed_region:
        n += 1
        run = run + 1 if b == last else 1
        last = b
        if run == 5:  # a stuff bit of the other polarity, which starts a new run
            n += 1
            last, run = 1 - b, 1
    return n + 13  # CRC delimiter, ACK slot and delimiter, EOF (7), interframe space (3)


def test_wire_model_matches_the_unstuffed_length():
    # a frame of alternating bits stuffs little; all-zero id and data stuff a lot
    for dlc in range(9):
        assert 47 + 8 * dlc <= _wire_bits(0x555, bytes([0x55] * dlc)) <= 47 + 8 * dlc + 3
        assert _wire_bits(0x000, bytes(dlc)) >= 47 + 8 * dlc + (8 * dlc + 15) // 5


@settings(max_examples=300, deadline=None)
@given(can_id=st.integers(0, 0x7FF), data=st.binary(min_size=0, max_size=8))
def test_no_real_frame_is_longer_than_the_worst_case(can_id, data):
    assert 47 + 8 * len(data) <= _wire_bits(can_id, data) <= busload.worst_case_bits(len(data))


def test_a_zero_frame_stuffs_heavily():
    # id 0 with zero data is the classic heavy-stuffing case: well above the unstuffed length
    assert _wire_bits(0, bytes(8)) > 111 + 15


# ---------------------------------------------------------------------------------------------
# config load


@pytest.mark.parametrize("path", SHIPPED, ids=[p.stem for p in SHIPPED])
def test_every_shipped_config_is_within_budget(path):
    cfg = load_config(path)
    load = busload.bus_load(cfg)
    assert load["bitrate"] == cfg.bus.bitrate
    assert 0 < load["utilization"] <= busload.BUDGET_LIMIT == 0.5
    assert load["ok"] is True
    busload.check_bus_budget(cfg)  # does not raise
    assert cfg.control_rate_hz >= 250
    if cfg.name == "pipe_robot":
        assert cfg.control_rate_hz >= 500


def test_there_are_shipped_configs():
    assert {"five_unit_arm", "gripper", "pipe_robot"} <= {p.stem for p in SHIPPED}


def test_load_arithmetic_of_the_five_unit_arm():
    cfg = load_config(ROOT / "config" / "five_unit_arm.yaml")
    cfg = dataclasses.replace(cfg, control_rate_hz=250.0,
                              bus=dataclasses.replace(cfg.bus, bitrate=1_000_000, status_rate_hz=125.0,
                                                      heartbeat_rate_hz=10.0))
    load = busload.bus_load(cfg)
    rows = {r["name"]: r for r in load["messages"]}
    assert set(rows) == set(fp.message_names())
    # 5 tendon nodes, 1 shaft node
    assert rows["TendonSetpoint"]["frames_per_s"] == 5 * 250
    assert rows["ShaftSetpoint"]["frames_per_s"] == 250
    assert rows["TendonStatus"]["frames_per_s"] == 5 * 125
    assert rows["ShaftStatus"]["frames_per_s"] == 125
    assert rows["Heartbeat"]["frames_per_s"] == 6 * 10
    for name in ("EStop", "NodeCommand", "ParamRequest", "ParamResponse", "Identify"):
        assert rows[name]["frames_per_s"] == 0 and rows[name]["rate_hz"] is None
    assert rows["TendonSetpoint"]["bits_per_frame"] == 135  # DLC 8 since protocol 1.1
    assert rows["ShaftSetpoint"]["bits_per_frame"] == 135  # DLC 8 since protocol 1.2
    assert rows["TendonStatus"]["bits_per_frame"] == 135  # DLC 8
    assert rows["Heartbeat"]["bits_per_frame"] == 125  # DLC 7
    assert load["frames_per_s"] == 1250 + 250 + 625 + 125 + 60
    assert load["bits_per_s"] == 1250 * 135 + 250 * 135 + 750 * 135 + 60 * 125 == 311_250
    assert load["utilization"] == pytest.approx(0.31125)
    assert sum(r["utilization"] for r in rows.values()) == pytest.approx(load["utilization"])


def test_a_config_over_budget_is_refused():
    cfg = load_config(ROOT / "config" / "gripper.yaml")
    hot = dataclasses.replace(cfg, path="config/gripper.yaml", control_rate_hz=1000.0)
    load = busload.bus_load(hot)
    # (6 × 135 + 2 × 115) bits × 1000 Hz = 104 % from the setpoints alone
    assert load["utilization"] > 1.0
    assert load["ok"] is False
    with pytest.raises(ConfigError) as e:
        busload.check_bus_budget(hot)
    msg = str(e.value)
    assert msg.startswith("config/gripper.yaml: bus: over budget: ")
    assert f"{100 * load['utilization']:.1f} % of 1000000 bit/s (limit 50 %)" in msg
    assert "TendonSetpoint 6×1000 Hz" in msg


def test_budget_limit_is_inclusive_and_bitrate_matters():
    cfg = load_config(ROOT / "config" / "five_unit_arm.yaml")
    at_limit = dataclasses.replace(cfg, bus=dataclasses.replace(cfg.bus, bitrate=622_500))  # 311250 / 622500 = 0.5
    assert busload.bus_load(at_limit)["utilization"] == 0.5
    busload.check_bus_budget(at_limit)
    slower = dataclasses.replace(cfg, bus=dataclasses.replace(cfg.bus, bitrate=500_000))
    with pytest.raises(ConfigError, match=r"over budget: 62\.3 % of 500000 bit/s"):
        busload.check_bus_budget(slower)


# ---------------------------------------------------------------------------------------------
# CLI


def _parser():
    p = argparse.ArgumentParser(prog="plc")
    sub = p.add_subparsers(dest="command", required=True)
    busload_cli.register(sub)
    return p


@pytest.mark.parametrize("path", SHIPPED, ids=[p.stem for p in SHIPPED])
def test_cli_json(path, capsys):
    args = _parser().parse_args(["busload", "--config", str(path), "--json"])
    assert args.func(args) == 0
    out = json.loads(capsys.readouterr().out)
    want = busload.bus_load(load_config(path))
    assert out["bitrate"] == want["bitrate"]
    assert out["frames_per_s"] == want["frames_per_s"]
    assert out["utilization"] == want["utilization"]
    assert [m["name"] for m in out["messages"]] == fp.message_names()


def test_cli_table(capsys):
    path = ROOT / "config" / "pipe_robot.yaml"
    assert busload_cli.main(["--config", str(path)]) == 0
    out = capsys.readouterr().out
    util = busload.bus_load(load_config(path))["utilization"]
    assert out.splitlines()[-1].startswith("total")
    assert f"{100 * util:.1f} %" in out.splitlines()[-1]
    assert "TendonSetpoint" in out


def test_cli_bad_config_exits_2_naming_the_file(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\ncontrol_rate_hz: [\n")
    assert busload_cli.main(["--config", str(bad), "--json"]) == 2
    err = capsys.readouterr()
    assert err.out == ""
    assert str(bad) in err.err and "not valid YAML" in err.err
    missing = tmp_path / "missing.yaml"
    assert busload_cli.main(["--config", str(missing)]) == 2
    assert str(missing) in capsys.readouterr().err


def test_cli_over_budget_exits_1(tmp_path, capsys):
    text = (ROOT / "config" / "gripper.yaml").read_text().replace("control_rate_hz: 250", "control_rate_hz: 1000")
    hot = tmp_path / "hot_gripper.yaml"
    hot.write_text(text)
    rc = busload_cli.main(["--config", str(hot), "--json"])
    captured = capsys.readouterr()
    assert rc == 1  # read without the budget check, shown, then refused
    assert f"{hot}: bus: over budget" in captured.err


def test_docs_budget_table_is_current():
    import importlib.util

    spec = importlib.util.spec_from_file_location("gen_docs", ROOT / "tools" / "gen_docs.py")
    gen_docs = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(gen_docs)
    text = gen_docs.DOC.read_text()
    assert gen_docs.render(text) == text, "docs/protocol.md bus-budget table is stale: run tools/gen_docs.py"
    for path in SHIPPED:
        util = busload.bus_load(load_config(path))["utilization"]
        assert f"| `config/{path.name}` |" in text and f"| {100 * util:.1f} % |" in text
