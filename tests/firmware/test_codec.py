"""The generated codec (firmware_protocol/_codec.py) is fresh and does what cantools does.

``fp.encode``/``fp.decode`` run the generated codec; ``fp._encode_cantools``/``fp._decode_cantools``
run cantools' strict encode and scaled decode on the same DBC. For every message both must give
the same frame (byte for byte) or both refuse, for random in-range values (range ends, values off
the resolution grid, ints, floats, numpy floats, choice names), out-of-range and non-finite values,
values of the wrong type, missing and unknown signals, and random node ids; and decode random
payloads of every length under random ids to the same values of the same types, or both refuse.
"""

from __future__ import annotations

import importlib.util
import math
import shutil
import subprocess
import sys
import types
from decimal import Decimal
from pathlib import Path

import cantools
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import firmware_protocol as fp
from firmware_protocol import _codec

ROOT = Path(__file__).resolve().parents[2]
CODEC_PATH = ROOT / "firmware_protocol" / "_codec.py"
DB = cantools.database.load_file(str(fp.DBC_PATH), strict=True)
MESSAGES = {m.name: m for m in DB.messages}
REFUSED = "refused"


def _load_gen_codec():
    spec = importlib.util.spec_from_file_location("gen_codec", ROOT / "tools" / "gen_codec.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # its dataclasses look their module up
    spec.loader.exec_module(mod)
    return mod


# ---------------------------------------------------------------------------------------------
# staleness and the hash guard


def test_checked_in_codec_is_not_stale():
    gen = _load_gen_codec()
    assert CODEC_PATH.read_text() == gen.render(), (
        f"firmware_protocol/_codec.py stale against plc.dbc (or tools/gen_codec.py changed): "
        f"run tools/gen_codec.py")
    assert not gen.is_stale(CODEC_PATH)
    assert gen.main(["--check"]) == 0


def test_stale_check_notices_a_changed_dbc(tmp_path):
    gen = _load_gen_codec()
    dbc = tmp_path / "plc.dbc"
    dbc.write_text(fp.DBC_PATH.read_text().replace("0|8@1+ (1,0) [0|255] \"\" TENDON", "0|8@1+ (1,0) [0|200] \"\" TENDON", 1))
    assert gen.render(dbc) != gen.render()
    assert f"# dbc_hash {fp.dbc_hash(dbc)}\n" in gen.render(dbc)
    assert gen.is_stale(CODEC_PATH, dbc)
    stale_copy = tmp_path / "_codec.py"
    stale_copy.write_text(CODEC_PATH.read_text().replace("255.000001", "200.000001", 1))
    assert gen.main(["--check", "-o", str(stale_copy)]) == 1
    assert gen.main(["--check", "-o", str(tmp_path / "missing.py")]) == 1


def test_codec_carries_the_dbc_hash_and_is_in_use():
    assert _codec.DBC_HASH == fp.dbc_hash()
    assert CODEC_PATH.read_text().splitlines()[1] == f"# dbc_hash {fp.dbc_hash()}"
    assert fp._generated is _codec
    assert fp.encode is not fp._encode_cantools and fp.decode is not fp._decode_cantools
    assert set(_codec.MESSAGES) == set(MESSAGES)


def test_a_codec_from_another_dbc_is_not_used():
    other = types.SimpleNamespace(DBC_HASH="00000000", MESSAGES=_codec.MESSAGES)
    with pytest.warns(RuntimeWarning, match=r"another plc\.dbc \(hash 00000000, the DBC's is [0-9a-f]{8}\)"):
        assert fp._generated_codec_if_fresh(other, fp.dbc_hash()) is None
    with pytest.warns(RuntimeWarning, match="hash None"):
        assert fp._generated_codec_if_fresh(types.SimpleNamespace(), fp.dbc_hash()) is None
    assert fp._generated_codec_if_fresh(_codec, fp.dbc_hash()) is _codec


@pytest.mark.slow
@pytest.mark.parametrize("damage", ["another hash", "broken"])
def test_import_falls_back_to_cantools_for_a_stale_or_broken_codec(tmp_path, damage):
    pkg = tmp_path / "firmware_protocol"
    shutil.copytree(ROOT / "firmware_protocol", pkg, ignore=shutil.ignore_patterns("__pycache__", "c"))
    if damage == "broken":
        (pkg / "_codec.py").write_text("def (:\n")
    else:
        text = (pkg / "_codec.py").read_text()
        (pkg / "_codec.py").write_text(text.replace(f'DBC_HASH = "{fp.dbc_hash()}"', 'DBC_HASH = "0badc0de"'))
    probe = ("import firmware_protocol as fp; assert fp._generated is None; "
             "assert fp.encode is fp._encode_cantools and fp.decode is fp._decode_cantools; "
             "f = fp.encode('TendonSetpoint', 2, position_mm=-4.5, mode=2, counter=7, tension_n=42.42); "
             "print(f.data.hex(), fp.decode(f).signals['tension_n'])")
    r = subprocess.run([sys.executable, "-c", probe], cwd=tmp_path, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == [fp.encode("TendonSetpoint", 2, position_mm=-4.5, mode=2, counter=7,
                                          tension_n=42.42).data.hex(), "42.42"]
    want = "another plc.dbc (hash 0badc0de" if damage == "another hash" else "_codec.py unusable (SyntaxError"
    assert want in r.stderr and "encoding through cantools" in r.stderr


def test_generator_refuses_what_it_does_not_implement(tmp_path):
    gen = _load_gen_codec()
    dbc = tmp_path / "plc.dbc"
    dbc.write_text(fp.DBC_PATH.read_text().replace("SG_ reason : 0|8@1+", "SG_ reason : 7|8@0+", 1))
    with pytest.raises(gen.UnsupportedDbc, match="EStop.reason: big-endian"):
        gen.render(dbc)


# ---------------------------------------------------------------------------------------------
# encode: the same bytes, or both refuse


def _raw_range(sig) -> tuple[int, int]:
    c = sig.conversion
    return round((sig.minimum - c.offset) / c.scale), round((sig.maximum - c.offset) / c.scale)


def _valid_value(sig) -> st.SearchStrategy:
    """Values cantools encodes: on and off the resolution grid, the range ends and a hair past them."""
    c = sig.conversion
    lo, hi, scale, off = sig.minimum, sig.maximum, c.scale, c.offset
    tol = abs(scale) * 1e-6
    raw_lo, raw_hi = _raw_range(sig)
    raws = st.integers(raw_lo, raw_hi)
    on_grid = raws.map(lambda r: r * scale + off)
    fractions = st.sampled_from([0.5, -0.5, 0.4999999, 0.5000001, 0.25, -0.75, 1e-9])
    off_grid = st.tuples(raws, fractions).map(lambda t: (t[0] + t[1]) * scale + off).filter(lambda v: lo <= v <= hi)
    ends = st.sampled_from([lo, hi, float(lo), float(hi), lo - tol / 2, hi + tol / 2, np.float64(hi)])
    return st.one_of(on_grid, off_grid, ends, st.floats(lo, hi), st.integers(math.ceil(lo), math.floor(hi)))


def _any_value(sig) -> st.SearchStrategy:
    """Just beyond the tolerance, off the range by the choice rule, non-finite, huge, ill-typed, choice names."""
    c = sig.conversion
    lo, hi, scale = sig.minimum, sig.maximum, c.scale
    tol = abs(scale) * 1e-6
    beyond = st.sampled_from([lo - 2 * tol, hi + 2 * tol, lo - scale / 2, hi + scale / 2, lo - scale, hi + scale,
                              -0.3, -0.5, -0.6, -0.0, math.nan, math.inf, -math.inf, 10**30, -(10**30)])
    names = [str(v) for v in (c.choices or {}).values()]
    odd = st.sampled_from([None, "x", "", True, False, np.float64(0.5), np.int64(1), np.float32(1), Decimal(1), [1],
                           *names, *(n.lower() for n in names)])
    return st.one_of(beyond, beyond, odd, st.integers(int(lo) - 3, int(hi) + 3), st.floats(), st.integers())


def _signals(msg) -> st.SearchStrategy:
    """Every signal valid, then a few replaced by anything; sometimes signals dropped or added."""
    valid = st.fixed_dictionaries({s.name: _valid_value(s) for s in msg.signals})
    anything = {s.name: _any_value(s) for s in msg.signals}
    names = [s.name for s in msg.signals]

    @st.composite
    def signals(draw) -> dict:
        values = draw(valid)
        for name in draw(st.lists(st.sampled_from(names), max_size=3)):
            values[name] = draw(anything[name])
        if draw(st.integers(0, 5)) == 0:
            for name in draw(st.sets(st.sampled_from(names), max_size=2)):
                del values[name]
            values.update(draw(st.dictionaries(st.sampled_from(["x", "Mode", "counter_", "tension"]),
                                               st.integers(0, 3), max_size=2)))
        return values

    return signals()


def _frame_or_refused(encode, name, node_id, values):
    try:
        return encode(name, node_id, **values)
    except fp.ProtocolError:
        return REFUSED


@pytest.mark.slow
@pytest.mark.parametrize("name", list(MESSAGES))
def test_encode_matches_cantools(name):
    msg = MESSAGES[name]
    node_ids = st.sampled_from([0]) if fp.is_broadcast(name) else st.integers(1, fp.NODE_ID_MASK)

    @settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
    @given(values=_signals(msg), node_id=st.one_of(node_ids, node_ids, st.integers(-2, 130)))
    def check(values, node_id):
        want = _frame_or_refused(fp._encode_cantools, name, node_id, values)
        got = _frame_or_refused(fp.encode, name, node_id, values)
        assert got == want, (values, node_id)
        if got is not REFUSED:
            assert type(got.data) is bytes and len(got.data) == msg.length

    check()


@pytest.mark.parametrize("name", list(MESSAGES))
def test_every_signal_at_and_around_its_range_ends_matches_cantools(name):
    msg = MESSAGES[name]
    node_id = 0 if fp.is_broadcast(name) else 9
    base = {s.name: s.minimum for s in msg.signals}
    for s in msg.signals:
        lo, hi, scale = s.minimum, s.maximum, abs(s.conversion.scale)
        tol = scale * 1e-6
        around = [lo, hi, lo - tol / 2, hi + tol / 2, lo - 2 * tol, hi + 2 * tol, lo + scale * 0.5, hi - scale * 0.5,
                  lo - scale * 0.5, hi + scale * 0.5, lo + scale * 0.4999, hi - scale * 0.5001, lo - 0.3, -0.5, -0.6]
        for v in around:
            values = {**base, s.name: v}
            want = _frame_or_refused(fp._encode_cantools, name, node_id, values)
            assert _frame_or_refused(fp.encode, name, node_id, values) == want, (s.name, v)


def test_cantools_quirks_the_codec_copies():
    """What a reader would not guess (the comparisons above hold the codec to each of them too)."""
    base = {"position_mm": 0.0, "mode": 0, "counter": 0, "tension_n": 0.0}
    for encode in (fp.encode, fp._encode_cantools):
        def raw(**kw):
            return encode("TendonSetpoint", 1, **{**base, **kw}).data

        # Python's round: halves go to the even raw (the generated C rounds them away from zero)
        assert raw(mode=2.5)[4] == 2 and raw(mode=3.5)[4] == 4 and raw(counter=0.5)[5] == 0
        # a value just past the range passes (tolerance |scale| * 1e-6) and encodes the end raw
        assert raw(tension_n=-0.000000009)[6:8] == bytes(2)
        # the range check is skipped when the raw is in the value table: mode -0.5 rounds to HOLD
        assert raw(mode=-0.5)[4] == 0 and raw(mode="TENSION")[4] == 2
        with pytest.raises(fp.ProtocolError):
            raw(counter=-0.5)  # no value table: the range check applies
        with pytest.raises(fp.ProtocolError):
            raw(mode=-0.6)  # rounds to -1, not in the table


# ---------------------------------------------------------------------------------------------
# decode: the same values of the same types, or both refuse


def _decoded_or_refused(decode, frame):
    try:
        d = decode(frame)
    except fp.ProtocolError:
        return REFUSED
    return d.name, d.node_id, list(d.signals.items()), [type(v) for v in d.signals.values()]


KNOWN_IDS = sorted({0} | {m.frame_id | n for m in DB.messages if m.frame_id for n in (0, 1, 2, 64, 126, 127)})


@pytest.mark.slow
@settings(max_examples=1000, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(can_id=st.one_of(st.sampled_from(KNOWN_IDS), st.sampled_from(KNOWN_IDS), st.integers(-3, 0x802),
                        st.integers(-(2**40), 2**40)),
       data=st.one_of(st.binary(max_size=9), st.binary(min_size=6, max_size=8), st.binary(max_size=64)))
def test_decode_matches_cantools(can_id, data):
    frame = fp.Frame(can_id, data)
    want = _decoded_or_refused(fp._decode_cantools, frame)
    got = _decoded_or_refused(fp.decode, frame)
    assert got == want, frame


@pytest.mark.parametrize("name", list(MESSAGES))
def test_every_payload_length_decodes_like_cantools(name):
    msg = MESSAGES[name]
    can_id = fp.frame_id(name, 0 if fp.is_broadcast(name) else 5)
    for n in range(0, 17):
        for fill in (b"\x00", b"\xff", b"\x80", b"\x7f", b"\x5a"):
            frame = fp.Frame(can_id, fill * n)
            assert _decoded_or_refused(fp.decode, frame) == _decoded_or_refused(fp._decode_cantools, frame)
    assert _decoded_or_refused(fp.decode, fp.Frame(can_id, bytes(msg.length))) is not REFUSED


def test_decoded_types_are_cantools_types():
    """Scale 1 and offset 0: the raw int; any other scale: a float (cantools, scaling=True)."""
    for m in DB.messages:
        d = fp.decode(fp.Frame(fp.frame_id(m.name, 0 if fp.is_broadcast(m.name) else 1), bytes(m.length)))
        for s in m.signals:
            identity = s.conversion.scale == 1 and s.conversion.offset == 0
            assert type(d.signals[s.name]) is (int if identity else float), (m.name, s.name)


def test_hot_path_objects_are_the_dataclasses_field_for_field():
    f = fp.encode("ShaftStatus", 4, angle_rad=-1.5, velocity_rad_s=0.25, torque_nmm=-7, counter=3)
    ref = fp._encode_cantools("ShaftStatus", 4, angle_rad=-1.5, velocity_rad_s=0.25, torque_nmm=-7, counter=3)
    assert type(f) is fp.Frame and f == ref and hash(f) == hash(ref) and repr(f) == repr(ref)
    d, ref_d = fp.decode(f), fp._decode_cantools(f)
    assert type(d) is fp.Decoded and d == ref_d and repr(d) == repr(ref_d)
    with pytest.raises(AttributeError):
        d.node_id = 5  # still frozen
    with pytest.raises(RuntimeError, match="Frame's fields changed"):
        fp._slot_setters(fp.Frame, ("can_id",))
