"""The generated C codec (firmware_protocol/c/) is fresh and agrees with the Python codec.

The harness (tests/firmware/c_harness/harness.c) is compiled with the system C compiler together with
the checked-in plc.c and a per-message glue table generated here from the DBC; it encodes and
decodes on request over stdin/stdout. For every message and several values per signal (both
ends of each signal's range, zero, interior and off-grid values), C and Python must produce the
same bytes, and decode the same bytes to the same raw and physical values.
"""

from __future__ import annotations

import importlib.util
import random
import shutil
import subprocess
from pathlib import Path

import cantools
import pytest
from cantools.database.can.c_source import camel_to_snake_case

import firmware_protocol as fp

ROOT = Path(__file__).resolve().parents[2]
C_DIR = ROOT / "firmware_protocol" / "c"
HARNESS_DIR = Path(__file__).resolve().parent / "c_harness"
DB = cantools.database.load_file(str(fp.DBC_PATH), strict=True)
MESSAGES = list(DB.messages)


def _load_gen_c():
    spec = importlib.util.spec_from_file_location("gen_c", ROOT / "tools" / "gen_c.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


# ---------------------------------------------------------------------------------------------
# staleness


def test_checked_in_c_is_not_stale(tmp_path):
    gen_c = _load_gen_c()
    gen_c.write(tmp_path)
    fresh = sorted(p.name for p in tmp_path.iterdir())
    assert fresh == ["plc.c", "plc.h", "plc_protocol_ids.h"]
    checked_in = sorted(p.name for p in C_DIR.iterdir() if p.is_file())
    assert checked_in == fresh, f"{C_DIR}: files differ from what tools/gen_c.py writes"
    stale = [n for n in fresh if (tmp_path / n).read_text() != (C_DIR / n).read_text()]
    assert not stale, (
        f"firmware_protocol/c/{', '.join(stale)} stale against plc.dbc (or cantools "
        f"{cantools.__version__} generates differently): run tools/gen_c.py"
    )
    assert gen_c.stale_files(C_DIR) == []


def test_stale_check_notices_a_changed_dbc(tmp_path):
    gen_c = _load_gen_c()
    gen_c.write(tmp_path)
    (tmp_path / "plc.h").write_text((tmp_path / "plc.h").read_text().replace("0x100u", "0x101u", 1))
    (tmp_path / "extra.c").write_text("")
    assert gen_c.stale_files(tmp_path) == ["plc.h", "extra.c"]
    assert gen_c.main(["--check", "-o", str(tmp_path)]) == 1


def test_ids_header_carries_hash_and_version():
    text = (C_DIR / "plc_protocol_ids.h").read_text()
    assert f"#define PLC_DBC_HASH 0x{fp.dbc_hash().upper()}u" in text
    assert f"#define PLC_PROTOCOL_VERSION_MAJOR {fp.PROTOCOL_VERSION[0]}u" in text
    assert "#define PLC_NODE_ID_MASK 0x7Fu" in text
    for m in MESSAGES:
        assert f"PLC_{camel_to_snake_case(m.name).upper()}_BASE_ID" in text


# ---------------------------------------------------------------------------------------------
# harness


def _glue_source() -> str:
    """Per-message encode/decode wrappers over the generated API, and the harness table."""
    out = ['#include "harness.h"', '#include "plc.h"', ""]
    rows = []
    for m in MESSAGES:
        snake = camel_to_snake_case(m.name)
        sigs = [camel_to_snake_case(s.name) for s in m.signals]
        enc = [f"static int enc_{snake}(const double *phys, uint8_t *out, size_t size)", "{",
               f"    struct plc_{snake}_t msg;", f"    plc_{snake}_init(&msg);"]
        for i, s in enumerate(sigs):
            enc.append(f"    msg.{s} = plc_{snake}_{s}_encode(phys[{i}]);")
        enc += [f"    return plc_{snake}_pack(out, &msg, size);", "}", ""]
        dec = [f"static int dec_{snake}(const uint8_t *in, size_t size, long long *raw, double *phys)", "{",
               f"    struct plc_{snake}_t msg;",
               f"    int rc = plc_{snake}_unpack(&msg, in, size);",
               "    if (rc != 0) return rc;"]
        for i, s in enumerate(sigs):
            dec.append(f"    raw[{i}] = (long long)msg.{s};")
            dec.append(f"    phys[{i}] = plc_{snake}_{s}_decode(msg.{s});")
        dec += ["    return 0;", "}", ""]
        out += enc + dec
        names = ", ".join(f'"{s.name}"' for s in m.signals)
        rows.append(f'    {{"{m.name}", 0x{m.frame_id:03X}u, {m.length}u, {len(sigs)}u, {{{names}}}, '
                    f"enc_{snake}, dec_{snake}}},")
    out.append("const struct harness_message harness_messages[] = {")
    out += rows
    out += ["};", f"const size_t harness_message_count = {len(MESSAGES)};", ""]
    return "\n".join(out)


def _compiler() -> str | None:
    return shutil.which("cc") or shutil.which("gcc") or shutil.which("clang")


@pytest.fixture(scope="module")
def harness(tmp_path_factory):
    cc = _compiler()
    if cc is None:
        pytest.skip("no C compiler (cc, gcc or clang) on PATH: cannot compile the generated C codec")
    build = tmp_path_factory.mktemp("c_harness")
    glue = build / "table.c"
    glue.write_text(_glue_source())
    exe = build / "harness"
    cmd = [cc, "-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-Wno-unused-function",
           f"-I{C_DIR}", f"-I{HARNESS_DIR}",
           str(HARNESS_DIR / "harness.c"), str(glue), str(C_DIR / "plc.c"), "-lm", "-o", str(exe)]
    res = subprocess.run(cmd, capture_output=True, text=True)
    assert res.returncode == 0, f"compiling the C codec failed:\n{' '.join(cmd)}\n{res.stderr}"

    def run(lines: list[str]) -> list[str]:
        r = subprocess.run([str(exe)], input="".join(l + "\n" for l in lines), capture_output=True,
                           text=True, timeout=30)
        assert r.returncode == 0, r.stderr
        return r.stdout.splitlines()

    return run


def _raw_values(sig) -> list[int]:
    """Raw integers to try for a signal: both ends of its range, zero, and seeded interior values."""
    lo = round((sig.minimum - sig.offset) / sig.scale)
    hi = round((sig.maximum - sig.offset) / sig.scale)
    rng = random.Random(f"{sig.name}:{sig.length}:{lo}:{hi}")
    vals = [lo, hi, lo + 1, hi - 1, (lo + hi) // 2]
    if lo <= 0 <= hi:
        vals += [0, 1] if hi >= 1 else [0]
        if lo < 0:
            vals.append(-1)
    vals += [rng.randint(lo, hi) for _ in range(6)]
    return vals


def _cases(msg) -> list[dict[str, float]]:
    """Rows of physical values for ``msg``: row k takes each signal's k-th candidate (cycling)."""
    per_sig = {s.name: _raw_values(s) for s in msg.signals}
    n = max(len(v) for v in per_sig.values())
    rows = []
    for k in range(n):
        rows.append({s.name: per_sig[s.name][k % len(per_sig[s.name])] * s.scale + s.offset for s in msg.signals})
    return rows


def _off_grid_cases(msg) -> list[dict[str, float]]:
    """Interior values a fraction of an LSB off the grid (never a half: C and Python round halves
    differently, away from zero and to even)."""
    rows = []
    for frac in (0.3, 0.7, -0.3, -0.7):
        row = {}
        for s in msg.signals:
            lo = round((s.minimum - s.offset) / s.scale)
            hi = round((s.maximum - s.offset) / s.scale)
            raw = (lo + hi) // 2 + 3
            row[s.name] = (raw + frac) * s.scale + s.offset
        rows.append(row)
    return rows


def _parse_decode(line: str, msg) -> tuple[list[int], list[float]]:
    assert line.startswith("OK "), line
    raw_s, phys_s = line[3:].split(" |")
    raw = [int(x) for x in raw_s.split()]
    phys = [float(x) for x in phys_s.split()]
    assert len(raw) == len(phys) == len(msg.signals), line
    return raw, phys


@pytest.mark.slow
def test_harness_reports_version_and_hash(harness):
    (line,) = harness(["V"])
    assert line == f"V {fp.PROTOCOL_VERSION[0]} {fp.PROTOCOL_VERSION[1]} {fp.dbc_hash()} {fp.NODE_ID_MASK}"


def test_harness_covers_every_message(harness):
    lines = harness(["L"])
    assert lines[-1] == "END"
    got = {}
    for line in lines[:-1]:
        _, name, base, dlc, *sigs = line.split()
        got[name] = (int(base, 16), int(dlc), sigs)
    want = {m.name: (m.frame_id, m.length, [s.name for s in m.signals]) for m in MESSAGES}
    assert got == want
    assert set(got) == set(fp.message_names())


@pytest.mark.parametrize("msg", MESSAGES, ids=[m.name for m in MESSAGES])
def test_c_and_python_encode_alike(harness, msg):
    rows = _cases(msg) + _off_grid_cases(msg)
    lines = harness([f"E {msg.name} " + " ".join(repr(row[s.name]) for s in msg.signals) for row in rows])
    assert len(lines) == len(rows)
    c_bytes = []
    for row, line in zip(rows, lines):
        assert line.startswith("OK "), f"{msg.name} {row}: {line}"
        data_c = bytes.fromhex(line[3:])
        data_py = bytes(msg.encode(row, scaling=True, strict=True))
        assert data_c == data_py, f"{msg.name} {row}: C {data_c.hex()} != Python {data_py.hex()}"
        c_bytes.append(data_c)
        # the C-encoded frame decodes in Python to the values, within one LSB
        frame = fp.Frame(fp.frame_id(msg.name, 0 if fp.is_broadcast(msg.name) else 5), data_c)
        dec = fp.decode(frame)
        assert dec.name == msg.name
        for s in msg.signals:
            assert abs(dec.signals[s.name] - row[s.name]) <= s.scale * 0.5 + 1e-9 * abs(row[s.name]), (msg.name, s.name)
    # the extremes really went through: first row is every signal at its minimum, second its maximum
    lo = msg.decode(c_bytes[0], scaling=False, decode_choices=False)
    hi = msg.decode(c_bytes[1], scaling=False, decode_choices=False)
    for s in msg.signals:
        assert lo[s.name] == round((s.minimum - s.offset) / s.scale)
        assert hi[s.name] == round((s.maximum - s.offset) / s.scale)


@pytest.mark.parametrize("msg", MESSAGES, ids=[m.name for m in MESSAGES])
def test_c_and_python_decode_alike(harness, msg):
    payloads = [bytes(msg.encode(row, scaling=True, strict=True)) for row in _cases(msg)]
    rng = random.Random(msg.name)
    payloads += [bytes(rng.getrandbits(8) for _ in range(msg.length)) for _ in range(20)]
    payloads += [b"\x00" * msg.length, b"\xff" * msg.length]
    lines = harness([f"D {msg.name} {p.hex() or '-'}" for p in payloads])
    assert len(lines) == len(payloads)
    for data, line in zip(payloads, lines):
        raw_c, phys_c = _parse_decode(line, msg)
        raw_py = msg.decode(data, scaling=False, decode_choices=False)
        phys_py = msg.decode(data, scaling=True, decode_choices=False)
        assert raw_c == [raw_py[s.name] for s in msg.signals], f"{msg.name} {data.hex()}"
        assert phys_c == [float(phys_py[s.name]) for s in msg.signals], f"{msg.name} {data.hex()}"


@pytest.mark.parametrize("msg", [m for m in MESSAGES if m.length > 0], ids=lambda m: m.name)
def test_c_refuses_a_short_frame_like_python(harness, msg):
    short = b"\x00" * (msg.length - 1)
    (line,) = harness([f"D {msg.name} {short.hex() or '-'}"])
    assert line.startswith("ERR unpack"), line
    with pytest.raises(fp.ProtocolError):
        fp.decode(fp.Frame(fp.frame_id(msg.name, 0 if fp.is_broadcast(msg.name) else 1), short))
