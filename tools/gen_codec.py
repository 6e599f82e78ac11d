#!/usr/bin/env python3
"""Regenerate ``firmware_protocol/_codec.py`` from ``firmware_protocol/plc.dbc``.

The generated module encodes and decodes every message with a precompiled ``struct`` layout: a
signal that is a whole byte-aligned 8/16/32/64-bit field is a struct field; other signals (a
24-bit field, two 12-bit fields sharing a byte) travel as unsigned pieces covering their bytes,
joined and split with int bit arithmetic. It does exactly what cantools' strict encode and scaled
decode do (``Message.encode(..., scaling=True, strict=True)``, ``Message.decode(...,
decode_choices=False, scaling=True)``), which ``tests/firmware/test_codec.py`` holds it to:

- encode: raw = ``round((value - offset) / scale)`` (Python's ``round``: halves go to the even
  integer) or ``round(value)`` for a signal of scale 1 and offset 0; the value must lie in the
  DBC's ``[min|max]`` widened by ``|scale| * 1e-6``, except that a value whose raw is in the
  signal's value table skips the range check; a choice name (a string) encodes as its raw value;
- decode: ``raw * scale + offset`` (a float), or the raw int for scale 1 and offset 0.

The DBC is read with cantools here, never at run time. The output carries ``dbc_hash()`` of the
DBC it came from; ``firmware_protocol`` does not use a file whose hash is not the DBC's.

    python tools/gen_codec.py            # regenerate in place
    python tools/gen_codec.py --check    # exit 1 if the checked-in file is stale
    python tools/gen_codec.py -o FILE    # write somewhere else
"""

from __future__ import annotations

import argparse
import struct
import sys
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import cantools  # noqa: E402
from cantools.database.can.c_source import camel_to_snake_case  # noqa: E402
from cantools.database.conversion import (  # noqa: E402
    IdentityConversion, LinearConversion, NamedSignalConversion,
)

import firmware_protocol as fp  # noqa: E402

OUT_PATH = ROOT / "firmware_protocol" / "_codec.py"
STRUCT_CODES = {(8, False): "B", (8, True): "b", (16, False): "H", (16, True): "h",
                (32, False): "I", (32, True): "i", (64, False): "Q", (64, True): "q"}


class UnsupportedDbc(ValueError):
    """A DBC feature this generator does not implement (it refuses rather than guess)."""


@dataclass(frozen=True)
class SignalPlan:
    name: str
    start: int
    length: int
    signed: bool
    scale: float  # 1 and offset 0: identity (raw int out, round(value) in)
    offset: float
    minimum: float
    maximum: float
    low: float  # the range check's bounds: cantools' [min|max] widened by |scale| * 1e-6
    high: float
    choices: dict[str, int]  # choice name → raw; empty when the signal has no value table

    @property
    def identity(self) -> bool:
        return self.scale == 1 and self.offset == 0

    @property
    def raw_bounds(self) -> tuple[int, int]:
        if self.signed:
            return -(1 << (self.length - 1)), (1 << (self.length - 1)) - 1
        return 0, (1 << self.length) - 1

    def raw_expr(self, x: str) -> str:
        if self.identity:
            return f"round({x})"
        if self.offset == 0:
            return f"round({x} / {self.scale!r})"
        return f"round(({x} - {self.offset!r}) / {self.scale!r})"

    def scaled_expr(self, raw: str) -> str:
        if self.identity:
            return raw
        if self.offset == 0 and self.scale > 0:  # "+ 0" cannot change a nonzero float or +0.0
            return f"{raw} * {self.scale!r}"
        return f"{raw} * {self.scale!r} + {self.offset!r}"

    def raw_of(self, value: float) -> int:
        """What ``raw_expr`` computes (``x - 0`` is ``x`` for every finite float)."""
        return round(value) if self.identity else round((value - self.offset) / self.scale)

    def range_keeps_raw_in_bits(self) -> bool:
        """True when every value passing the range check rounds to a raw the bits can hold.

        Float division and round are monotonic, so the raws of the two bounds bound them all.
        """
        ends = [self.raw_of(v) for v in (self.low, self.high)]
        lo, hi = self.raw_bounds
        return lo <= min(ends) and max(ends) <= hi


def _conversion_of(msg, sig):
    conv = sig.conversion
    inner = conv._conversion if isinstance(conv, NamedSignalConversion) else conv
    if type(inner) not in (IdentityConversion, LinearConversion) or inner.is_float:
        raise UnsupportedDbc(f"{msg.name}.{sig.name}: conversion {inner!r} is not supported "
                             "(integer signals with a linear scale only)")
    return conv


def plan_signal(msg, sig) -> SignalPlan:
    where = f"{msg.name}.{sig.name}"
    if sig.byte_order != "little_endian":
        raise UnsupportedDbc(f"{where}: big-endian signals are not supported")
    if sig.minimum is None or sig.maximum is None:
        raise UnsupportedDbc(f"{where}: no [min|max] range (the generated codec always checks one)")
    conv = _conversion_of(msg, sig)
    tolerance = abs(conv.scale) * 1e-6  # exactly cantools' Message._assert_signal_values_valid
    choices = {str(text): int(raw) for raw, text in (conv.choices or {}).items()}
    return SignalPlan(sig.name, sig.start, sig.length, sig.is_signed, conv.scale, conv.offset,
                      sig.minimum, sig.maximum, sig.minimum - tolerance, sig.maximum + tolerance, choices)


def plan_message(msg) -> list[SignalPlan]:
    if msg.is_container or msg.is_multiplexed():
        raise UnsupportedDbc(f"{msg.name}: container and multiplexed messages are not supported")
    if msg.is_extended_frame:
        raise UnsupportedDbc(f"{msg.name}: extended (29-bit) frames are not supported")
    plans = sorted((plan_signal(msg, s) for s in msg.signals), key=lambda p: p.start)
    for a, b in zip(plans, plans[1:]):
        if a.start + a.length > b.start:
            raise UnsupportedDbc(f"{msg.name}: signals {a.name} and {b.name} overlap")
    if plans and plans[-1].start + plans[-1].length > 8 * msg.length:
        raise UnsupportedDbc(f"{msg.name}: signal {plans[-1].name} runs past the {msg.length}-byte payload")
    return plans


@dataclass(frozen=True)
class Group:
    """Signals sharing bytes ``first_byte .. first_byte + n_bytes - 1``; one signal if it owns them."""

    first_byte: int
    n_bytes: int
    plans: tuple[SignalPlan, ...]

    @property
    def direct_code(self) -> str | None:
        """The struct code that is the signal itself: one whole byte-aligned 8/16/32/64-bit signal."""
        (p, *rest) = self.plans
        if rest or p.length != 8 * self.n_bytes:
            return None
        return STRUCT_CODES.get((p.length, p.signed))

    @property
    def pieces(self) -> list[tuple[int, str]]:
        """(bit offset in the group, unsigned struct code) covering the group's bytes, low first."""
        out, pos = [], 0
        while pos < self.n_bytes:
            size = next(n for n in (8, 4, 2, 1) if pos + n <= self.n_bytes)
            out.append((8 * pos, STRUCT_CODES[(8 * size, False)]))
            pos += size
        return out


def byte_groups(plans_by_start: list[SignalPlan]) -> list[Group]:
    groups: list[list[SignalPlan]] = []
    for p in plans_by_start:
        if groups and p.start // 8 <= (groups[-1][-1].start + groups[-1][-1].length - 1) // 8:
            groups[-1].append(p)
        else:
            groups.append([p])
    out = []
    for g in groups:
        first, last = g[0].start // 8, (g[-1].start + g[-1].length - 1) // 8
        out.append(Group(first, last - first + 1, tuple(g)))
    return out


def struct_format(groups: list[Group], n_bytes: int) -> str:
    fmt, pos = "<", 0
    for g in groups:
        fmt += "x" * (g.first_byte - pos)
        fmt += g.direct_code or "".join(code for _, code in g.pieces)
        pos = g.first_byte + g.n_bytes
    return fmt + "x" * (n_bytes - pos)


# ---------------------------------------------------------------------------------------------
# rendering


HEADER = '''\
# Generated by tools/gen_codec.py from firmware_protocol/plc.dbc: do not edit.
# dbc_hash {dbc_hash}
# Regenerate with `python tools/gen_codec.py`; tests/firmware/test_codec.py fails when this file is stale.
"""plc.dbc's codec in plain Python: what cantools' strict encode and scaled decode do, faster.

``MESSAGES[name] = (encode, decode)``: ``encode(signals)`` takes the dict of every signal of the
message (physical values, or choice names) and returns the payload, or raises ValueError naming
the signal; ``decode(payload)`` takes exactly the message's length and returns the physical
values (floats; raw ints where the scale is 1 and the offset 0).
"""

import struct

DBC_HASH = "{dbc_hash}"

_NUMBER = (int, float)


def _signal_set(message, names, signals):
    missing = [n for n in names if n not in signals]
    extra = sorted(str(n) for n in signals if n not in names)
    parts = ([f"missing signal(s) {{', '.join(missing)}}"] if missing else []) + (
        [f"unknown signal(s) {{', '.join(extra)}}"] if extra else [])
    return ValueError(f"{{'; '.join(parts)}} (a {{message}} has {{', '.join(names)}})")


def _not_a_number(name, value, choices):
    """The raw of a choice name; any other non-number is refused."""
    if isinstance(value, str) and choices:
        if value in choices:
            return choices[value]
        raise ValueError(f"signal {{name}}: {{value!r}} is not one of its choices ({{', '.join(choices)}})")
    kind = "a number or a choice name" if choices else "a number"
    raise ValueError(f"signal {{name}}: expected {{kind}}, got {{type(value).__name__}} {{value!r}}")


def _out_of_range(name, value, minimum, maximum, to_raw, choices):
    """cantools skips the range check for a value whose raw is in the value table."""
    if choices:
        try:
            raw = to_raw(value)
        except (OverflowError, ValueError):  # inf, nan
            raw = None
        if raw in choices.values():
            return raw
    if value != value or value in (float("inf"), float("-inf")):
        raise ValueError(f"signal {{name}} = {{value!r}} is not a finite number")
    raise ValueError(f"signal {{name}} = {{value!r}} is outside [{{minimum}}, {{maximum}}]")


def _raw_overflow(name, value, raw):
    raise ValueError(f"signal {{name}} = {{value!r}} encodes to raw {{raw}}, beyond its bits")
'''


def _encode_signal(p: SignalPlan, i: int, const: str) -> list[str]:
    x, r = f"x{i}", f"r{i}"
    choices = f"{const}_{p.name.upper()}_CHOICES" if p.choices else "None"
    to_raw = ("round" if p.identity else f"lambda v: {p.raw_expr('v')}") if p.choices else "None"
    lines = [
        f"    if not isinstance({x}, _NUMBER):",
        f"        {r} = _not_a_number({p.name!r}, {x}, {choices})",
        f"    elif {p.low!r} <= {x} <= {p.high!r}:",
        f"        {r} = {p.raw_expr(x)}",
        "    else:",
        f"        {r} = _out_of_range({p.name!r}, {x}, {p.minimum!r}, {p.maximum!r}, {to_raw}, {choices})",
    ]
    if not p.range_keeps_raw_in_bits():
        lo, hi = p.raw_bounds
        lines += [f"    if not {lo} <= {r} <= {hi}:", f"        _raw_overflow({p.name!r}, {x}, {r})"]
    return lines


def _mask(bits: int) -> str:
    return f"0x{(1 << bits) - 1:X}"


def _group_value_expr(g: Group, raw: dict[str, str]) -> str:
    """The group's bytes as one unsigned int, from the raws of its signals."""
    terms = []
    for p in g.plans:
        term = f"({raw[p.name]} & {_mask(p.length)})" if p.signed else raw[p.name]
        offset = p.start - 8 * g.first_byte
        terms.append(f"{term} << {offset}" if offset else term)
    return " | ".join(terms)


def _pack_args(groups: list[Group], raw: dict[str, str]) -> tuple[list[str], list[str]]:
    """(lines computing group values, the struct pack arguments in payload order)."""
    lines, args = [], []
    for k, g in enumerate(groups):
        if g.direct_code:
            args.append(raw[g.plans[0].name])
            continue
        lines.append(f"    g{k} = {_group_value_expr(g, raw)}")
        pieces = g.pieces
        for j, (offset, code) in enumerate(pieces):
            shifted = f"(g{k} >> {offset})" if offset else f"g{k}"
            top = j == len(pieces) - 1  # the group value has no bits above its last piece
            args.append(shifted if top else f"{shifted} & {_mask(8 * struct.calcsize(code))}")
    return lines, args


def _unpack_targets(groups: list[Group], raw: dict[str, str]) -> tuple[list[str], list[str], dict[str, str]]:
    """(struct unpack targets, lines joining pieces into group values, signal name → raw expr)."""
    targets, lines, exprs = [], [], {}
    for k, g in enumerate(groups):
        if g.direct_code:
            targets.append(raw[g.plans[0].name])
            exprs[g.plans[0].name] = raw[g.plans[0].name]
            continue
        names = [f"g{k}_{j}" for j in range(len(g.pieces))]
        targets += names
        if len(names) == 1:
            lines.append(f"    g{k} = {names[0]}")
        else:
            lines.append("    g{} = {}".format(k, " | ".join(
                f"{n} << {offset}" if offset else n for n, (offset, _) in zip(names, g.pieces))))
        for p in g.plans:
            offset = p.start - 8 * g.first_byte
            field = f"(g{k} >> {offset})" if offset else f"g{k}"
            if offset + p.length < 8 * g.n_bytes:
                field = f"({field} & {_mask(p.length)})"
            if p.signed:
                sign = f"0x{1 << (p.length - 1):X}"
                field = f"(({field} ^ {sign}) - {sign})"
            exprs[p.name] = field
    return targets, lines, exprs


def render_message(msg) -> str:
    plans_by_start = plan_message(msg)
    plans = sorted(plans_by_start, key=lambda p: [s.name for s in msg.signals].index(p.name))
    raw = {p.name: f"r{i}" for i, p in enumerate(plans)}
    groups = byte_groups(plans_by_start)
    snake = camel_to_snake_case(msg.name)
    const = snake.upper()
    names = tuple(p.name for p in plans)
    out = [f"_{const} = struct.Struct({struct_format(groups, msg.length)!r})", f"_{const}_SIGNALS = {names!r}"]
    for p in plans:
        if p.choices:
            out.append(f"_{const}_{p.name.upper()}_CHOICES = {p.choices!r}")
    out += ["", "", f"def encode_{snake}(signals):",
            f'    """{msg.name}: the signals dict → its {msg.length}-byte payload."""',
            f"    if len(signals) != {len(plans)}:",
            f"        raise _signal_set({msg.name!r}, _{const}_SIGNALS, signals)",
            "    try:"]
    out += [f"        x{i} = signals[{p.name!r}]" for i, p in enumerate(plans)]
    out += ["    except KeyError:", f"        raise _signal_set({msg.name!r}, _{const}_SIGNALS, signals) from None"]
    for i, p in enumerate(plans):
        out += _encode_signal(p, i, f"_{const}")
    group_lines, args = _pack_args(groups, raw)
    out += group_lines + [f"    return _{const}.pack({', '.join(args)})"]

    out += ["", "", f"def decode_{snake}(data):", f'    """{msg.name}: its {msg.length}-byte payload → the signals dict."""']
    targets, group_lines, exprs = _unpack_targets(groups, raw)
    out.append(f"    {', '.join(targets)}{',' if len(targets) == 1 else ''} = _{const}.unpack(data)")
    out += group_lines
    items = [f"{p.name!r}: {p.scaled_expr(exprs[p.name])}" for p in plans]
    one_line = f"    return {{{', '.join(items)}}}"
    if len(one_line) <= 110:
        out.append(one_line)
    else:
        out += ["    return {"] + [f"        {item}," for item in items] + ["    }"]
    return "\n".join(out)


def render(dbc_path: Path = fp.DBC_PATH) -> str:
    """The text of ``_codec.py`` for the DBC at ``dbc_path``."""
    db = cantools.database.load_file(str(dbc_path), strict=True)
    parts = [HEADER.format(dbc_hash=fp.dbc_hash(dbc_path))]
    for msg in db.messages:
        parts.append("\n\n" + render_message(msg) + "\n")
    table = ",\n".join(f"    {m.name!r}: (encode_{camel_to_snake_case(m.name)}, decode_{camel_to_snake_case(m.name)})"
                       for m in db.messages)
    parts.append(f"\n\nMESSAGES = {{\n{table},\n}}\n")
    return "".join(parts)


def is_stale(path: Path = OUT_PATH, dbc_path: Path = fp.DBC_PATH) -> bool:
    return not path.is_file() or path.read_text() != render(dbc_path)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-o", "--output", type=Path, default=OUT_PATH)
    ap.add_argument("--check", action="store_true", help="exit 1 if the file is stale")
    args = ap.parse_args(argv)
    try:
        text = render()
    except UnsupportedDbc as e:
        print(f"{fp.DBC_PATH}: {e}", file=sys.stderr)
        return 1
    if args.check:
        if not args.output.is_file() or args.output.read_text() != text:
            print(f"{args.output}: stale against {fp.DBC_PATH.name} (run tools/gen_codec.py)", file=sys.stderr)
            return 1
        print(f"{args.output}: up to date")
        return 0
    args.output.write_text(text)
    print(f"wrote {args.output}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
