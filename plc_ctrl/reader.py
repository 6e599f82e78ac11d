"""The one reader for every YAML the tools take (robot config, task, scenario; API payloads).

Two layers:

- ``load_yaml(path)``: bytes → plain Python data, refusing what could hurt before any schema
  sees it: files over ``MAX_BYTES``, bytes that are not UTF-8, nesting deeper than ``MAX_DEPTH``,
  more than ``MAX_ALIASES`` aliases or aliases that expand to more than ``MAX_ALIAS_NODES`` nodes
  (an alias bomb is refused while it is being read, never built, never echoed), an alias inside
  the node it names, duplicate keys (``<<`` merges may still be overridden), integers that do not
  fit a float. Safe loading only (no Python tags). Exponent floats without a dot (``1e-3``) are
  numbers, as in YAML 1.2.
- ``Reader(file, path, data)``: pulls typed, range-checked values out of one mapping, keeping the
  key path; unknown keys are errors (``finish``). Numbers are finite, normal (no denormals) and in
  the bounds the caller gives.

Every error is a ``ConfigError`` of ONE line of at most ``MAX_MESSAGE`` characters,
``file: key.path: what, got value`` (or ``file: line L, column C: what`` from the loader), with the
bad value shortened and non-printable characters escaped.
"""

from __future__ import annotations

import math
import os
import re
import stat
import sys
from pathlib import Path
from typing import Any, Callable, Iterable, NoReturn

import yaml

MAX_BYTES = 1 << 20  # 1 MiB
MAX_DEPTH = 64  # nested sequences and mappings (the shipped files need 7)
MAX_ALIASES = 1000
MAX_ALIAS_NODES = 100_000  # nodes that aliases may add by repeating what they name
MAX_MESSAGE = 300  # characters of one error line
MAX_VALUE_CHARS = 40  # of a bad value quoted in an error
MAX_NAME_CHARS = 64


class ConfigError(ValueError):
    """An input file (config, task, scenario) is wrong; the message names the file and key path.

    The message is always one line of at most ``MAX_MESSAGE`` characters: newlines and other
    non-printable characters are escaped, and a longer text is cut with "…".
    """

    def __init__(self, message: Any = ""):
        super().__init__(one_line(str(message)))


# ---------------------------------------------------------------------------------------------
# text of error lines


def one_line(text: str, limit: int = MAX_MESSAGE) -> str:
    """``text`` with non-printable characters escaped, cut to ``limit`` characters."""
    if not text.isprintable():
        text = "".join(ch if ch.isprintable() else ascii(ch)[1:-1] for ch in text)
    return text if len(text) <= limit else text[: limit - 1] + "…"


def describe(v: Any) -> str:
    """A short, printable description of a bad value for an error line (never its whole text)."""
    if v is None:
        return "nothing"
    if isinstance(v, bool):
        return f"boolean {v}"
    if isinstance(v, str):
        return f"string {short_repr(v)}"
    if isinstance(v, int):
        return f"number {format_int(v)}"
    if isinstance(v, float):
        return f"number {v:g}"
    if isinstance(v, (list, tuple)):
        text = _render(v, MAX_VALUE_CHARS)
        return text if len(text) <= MAX_VALUE_CHARS else f"a list of {len(v)} items"
    if isinstance(v, dict):
        return "a mapping"
    return type(v).__name__


def short_repr(v: Any, limit: int = MAX_VALUE_CHARS) -> str:
    """``repr`` of a string or key, shortened: ``'abcdef…' (5000 chars)``."""
    if isinstance(v, str):
        if len(v) <= limit:
            return repr(v)
        return f"{v[:limit]!r}… ({len(v)} chars)"
    text = _render(v, limit)
    return text if len(text) <= limit else text[: limit - 1] + "…"


def format_int(v: int) -> str:
    if abs(v) < 10**15:
        return str(v)
    digits = int(v.bit_length() * math.log10(2)) + 1  # str() of a huge int is slow, or refused
    return f"{'-' if v < 0 else ''}(an integer of about {digits} digits)"


def fmt(v: float) -> str:
    return f"{v:g}"


def _render(v: Any, budget: int) -> str:
    """repr-like text of ``v`` that stops once ``budget`` characters are out (cycles, bombs)."""
    if isinstance(v, (list, tuple)):
        parts = []
        used = 1
        for x in v:
            if used > budget:
                parts.append("…")
                break
            s = _render(x, budget - used)
            parts.append(s)
            used += len(s) + 2
        return "[" + ", ".join(parts) + "]"
    if isinstance(v, dict):
        return "{…}"
    if isinstance(v, bool) or v is None:
        return repr(v)
    if isinstance(v, int):
        return format_int(v)
    if isinstance(v, float):
        return fmt(v)
    if isinstance(v, str):
        return short_repr(v, max(budget, 8))
    return type(v).__name__


def range_problem(v: float, lo: float | None = None, hi: float | None = None,
                  lo_open: bool = False, hi_open: bool = False) -> str | None:
    """Why ``v`` is not a finite, normal number in the interval, or None if it is."""
    if not math.isfinite(v):
        return f"must be finite, got {fmt(v)}"
    if v != 0.0 and abs(v) < sys.float_info.min:
        return f"must be 0 or at least {sys.float_info.min:.3g} in magnitude (no denormals), got {fmt(v)}"
    bad_lo = lo is not None and (v <= lo if lo_open else v < lo)
    bad_hi = hi is not None and (v >= hi if hi_open else v > hi)
    if bad_lo or bad_hi:
        return f"must be {interval_words(lo, hi, lo_open, hi_open, fmt)}, got {fmt(v)}"
    return None


def interval_words(lo: Any, hi: Any, lo_open: bool = False, hi_open: bool = False, show: Callable = str) -> str:
    """"in [0, 10]", or, open on one side, "at least 0" / "greater than 0" / "at most 5" (a bound
    of None is no bound: never written as inf, which no number here may be)."""
    if lo is not None and hi is not None:
        return f"in {'(' if lo_open else '['}{show(lo)}, {show(hi)}{')' if hi_open else ']'}"
    if lo is not None:
        return f"{'greater than' if lo_open else 'at least'} {show(lo)}"
    if hi is not None:
        return f"{'less than' if hi_open else 'at most'} {show(hi)}"
    return "a number"


def as_float(v: Any) -> float | None:
    """``v`` as a float if it is a number (not a boolean) that fits one, else None."""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return None
    try:
        return float(v)
    except OverflowError:
        return None


def argument_problem(flag: str, value: float | int | None, lo: float | None = None, hi: float | None = None,
                     lo_open: bool = False, hi_open: bool = False) -> str | None:
    """One error line for a numeric command-line argument, or None if it is fine (None: not given).

    ``argument_problem("--duration-s", nan, lo=0, lo_open=True)`` →
    ``"--duration-s: must be finite, got nan"``.
    """
    if value is None:
        return None
    problem = range_problem(float(value), lo, hi, lo_open, hi_open)
    return None if problem is None else f"{flag}: {problem}"


# ---------------------------------------------------------------------------------------------
# the strict reader


_MISSING: Any = ...


class Reader:
    """Pulls typed, range-checked values out of one mapping, remembering the key path.

    ``file`` names the input in errors, ``path`` is this mapping's key path ("" at the top);
    ``data`` is the mapping and ``used`` the keys read so far (``finish`` refuses the rest).
    """

    def __init__(self, file: str, path: str, data: Any):
        self.file = file
        self.path = path
        if not isinstance(data, dict):
            self.fail(f"must be a mapping, got {describe(data)}")
        self.data = data
        self.used: set[str] = set()

    def where(self, key: str | None = None) -> str:
        if key is None:
            return self.path or "(top level)"
        return f"{self.path}.{key}" if self.path else key

    def fail(self, msg: str, key: str | None = None) -> NoReturn:
        raise ConfigError(f"{_short_file(self.file)}: {self.where(key)}: {msg}")

    def has(self, key: str) -> bool:
        return key in self.data

    def raw(self, key: str, default: Any = _MISSING) -> Any:
        self.used.add(key)
        if key not in self.data:
            if default is _MISSING:
                self.fail("missing required key", key)
            return default
        return self.data[key]

    # -- numbers -----------------------------------------------------------------------------
    def check_number(self, v: Any, key: str, lo: float | None = None, hi: float | None = None,
                     lo_open: bool = False, hi_open: bool = False) -> float:
        """``v`` (found at ``key``, e.g. ``"q_deg[2]"``) as a finite, normal float in range."""
        x = as_float(v)
        if x is None:
            what = "must be a number"
            if isinstance(v, int) and not isinstance(v, bool):
                what = "must be a number that fits a 64-bit float"
            self.fail(f"{what}, got {describe(v)}", key)
        problem = range_problem(x, lo, hi, lo_open, hi_open)
        if problem:
            self.fail(problem, key)
        return x

    def check_integer(self, v: Any, key: str, lo: int | None = None, hi: int | None = None) -> int:
        if isinstance(v, bool) or not isinstance(v, int):
            self.fail(f"must be an integer, got {describe(v)}", key)
        if (lo is not None and v < lo) or (hi is not None and v > hi):
            self.fail(f"must be {interval_words(lo, hi)}, got {format_int(v)}", key)
        return v

    def number(self, key: str, default: Any = _MISSING, lo: float | None = None, hi: float | None = None,
               lo_open: bool = False, hi_open: bool = False) -> float:
        return self.check_number(self.raw(key, default), key, lo, hi, lo_open, hi_open)

    def integer(self, key: str, default: Any = _MISSING, lo: int | None = None, hi: int | None = None) -> int:
        return self.check_integer(self.raw(key, default), key, lo, hi)

    def numbers(self, key: str, default: Any = _MISSING, length: int | None = None, lo: float | None = None,
                hi: float | None = None, what: str | None = None) -> tuple[float, ...]:
        """A list of numbers, each checked as ``key[i]``; ``length`` if it must have that many
        (``what`` then says what they are, e.g. "three numbers [x, y, z]")."""
        v = self.sequence(key, default)
        if length is not None and len(v) != length:
            self.fail(f"must be {what or f'{length} numbers'}, got {describe(v)}", key)
        return tuple(self.check_number(x, f"{key}[{i}]", lo, hi) for i, x in enumerate(v))

    def vec3(self, key: str, default: Any = _MISSING, bound: float = 1e6) -> tuple[float, float, float]:
        """Three numbers ``[x, y, z]``, each of magnitude at most ``bound``."""
        x, y, z = self.numbers(key, default, length=3, lo=-bound, hi=bound, what="three numbers [x, y, z]")
        return (x, y, z)

    def angle_deg(self, key: str, default: Any = _MISSING, limit_deg: float = 3600.0) -> float:
        """An angle in degrees (returned in degrees), of magnitude at most ``limit_deg``."""
        return self.number(key, default, lo=-limit_deg, hi=limit_deg)

    # -- other values ------------------------------------------------------------------------
    def string(self, key: str, default: Any = _MISSING) -> str:
        v = self.raw(key, default)
        if not isinstance(v, str) or not v:
            self.fail(f"must be a non-empty string, got {describe(v)}", key)
        return v

    def name(self, key: str, default: Any = _MISSING) -> str:
        """A name (of a robot, chain, group): printable, at most ``MAX_NAME_CHARS`` characters."""
        v = self.string(key, default)
        if len(v) > MAX_NAME_CHARS or not v.isprintable() or v != v.strip():
            self.fail(f"must be a name of at most {MAX_NAME_CHARS} printable characters without "
                      f"surrounding spaces, got {describe(v)}", key)
        return v

    def choice(self, key: str, options: Iterable[str], default: Any = _MISSING, what: str = "value") -> str:
        options = tuple(options)
        v = self.string(key, default)
        if v not in options:
            self.fail(f"unknown {what} {short_repr(v)} (known: {', '.join(options)})", key)
        return v

    def sequence(self, key: str, default: Any = _MISSING) -> list:
        v = self.raw(key, default)
        if not isinstance(v, list):
            self.fail(f"must be a list, got {describe(v)}", key)
        return v

    def child(self, key: str, default: Any = _MISSING) -> "Reader":
        return Reader(self.file, self.where(key), self.raw(key, default))

    def item(self, key: str, index: int, data: Any) -> "Reader":
        return Reader(self.file, f"{self.where(key)}[{index}]", data)

    def children(self, key: str, default: Any = _MISSING) -> list["Reader"]:
        """One reader per mapping in the list at ``key`` (``key[i]``)."""
        return [self.item(key, i, x) for i, x in enumerate(self.sequence(key, default))]

    def finish(self) -> None:
        unknown = sorted(set(self.data) - self.used, key=str)
        if unknown:
            known = ", ".join(sorted(self.used))
            self.fail(f"unknown key {short_repr(unknown[0])} (known here: {known})", None)


def _short_file(file: str, limit: int = 120) -> str:
    return file if len(file) <= limit else "…" + file[-(limit - 1):]


# ---------------------------------------------------------------------------------------------
# the hardened YAML loader


class _Refused(yaml.MarkedYAMLError):
    """The input is YAML but breaks one of the loader's limits or rules."""


def _refuse(problem: str, mark: Any) -> NoReturn:
    raise _Refused(problem=problem, problem_mark=mark)


_MERGE_TAG = "tag:yaml.org,2002:merge"


_BaseLoader = yaml.CSafeLoader if yaml.__with_libyaml__ else yaml.SafeLoader  # libyaml: ~8× faster


def _check_structure(text: str) -> None:
    """Depth, alias count, alias expansion and self-containing aliases, from the event stream
    alone: nothing is built, so a bomb costs no more than its own text."""
    depth = aliases = alias_nodes = 0
    open_frames: list[list[Any]] = [[None, 0]]  # [anchor, nodes so far] per open collection
    sizes: dict[str, int] = {}  # anchor → nodes in what it names, aliases expanded
    for event in yaml.parse(text, Loader=_BaseLoader):
        if isinstance(event, yaml.AliasEvent):
            if any(f[0] == event.anchor for f in open_frames):
                _refuse(f"alias *{short_repr(event.anchor)[1:-1]} is inside the node it names", event.start_mark)
            aliases += 1
            n = sizes.get(event.anchor, 1)
            alias_nodes += n
            open_frames[-1][1] += n
            if aliases > MAX_ALIASES:
                _refuse(f"more than {MAX_ALIASES} aliases", event.start_mark)
            if alias_nodes > MAX_ALIAS_NODES:
                _refuse(f"aliases expand to more than {MAX_ALIAS_NODES} nodes (an alias bomb?)", event.start_mark)
        elif isinstance(event, yaml.ScalarEvent):
            open_frames[-1][1] += 1
            if event.anchor is not None:
                sizes[event.anchor] = 1
        elif isinstance(event, yaml.CollectionStartEvent):
            depth += 1
            if depth > MAX_DEPTH:
                _refuse(f"nested deeper than {MAX_DEPTH} levels", event.start_mark)
            open_frames.append([event.anchor, 1])
        elif isinstance(event, yaml.CollectionEndEvent):
            depth -= 1
            anchor, n = open_frames.pop()
            if anchor is not None:
                sizes[anchor] = n
            open_frames[-1][1] += n


class _Loader(_BaseLoader):
    def __init__(self, stream: str):
        super().__init__(stream)
        self._checked: set[int] = set()

    def flatten_mapping(self, node):
        # before the first merge rewrites node.value: explicit keys only ("<<" may be overridden)
        if id(node) not in self._checked:
            self._checked.add(id(node))
            _refuse_duplicate_keys(self, node)
        super().flatten_mapping(node)

    def construct_yaml_int(self, node):
        try:
            v = super().construct_yaml_int(node)
            float(v)
        except (ValueError, OverflowError):
            _refuse(f"integer too large ({len(node.value)} characters): numbers must fit a 64-bit float",
                    node.start_mark)
        return v

    def construct_object(self, node, deep=False):
        try:
            return super().construct_object(node, deep)
        except (ValueError, OverflowError, TypeError) as e:  # e.g. the timestamp 2020-13-45
            _refuse(f"cannot read this value: {e}", node.start_mark)


def _refuse_duplicate_keys(loader: _Loader, node: yaml.MappingNode) -> None:
    first_line: dict[Any, int] = {}
    for key_node, _ in node.value:
        if not isinstance(key_node, yaml.ScalarNode) or key_node.tag == _MERGE_TAG:
            continue
        key = loader.construct_object(key_node)
        try:
            seen = key in first_line
        except TypeError:  # unhashable: the constructor says so
            continue
        if seen:
            _refuse(f"duplicate key {short_repr(key)} (first on line {first_line[key]})", key_node.start_mark)
        first_line[key] = key_node.start_mark.line + 1


_Loader.add_constructor("tag:yaml.org,2002:int", _Loader.construct_yaml_int)
# YAML 1.2 floats: 1e-3, 1.5e3 (PyYAML's YAML 1.1 wants a dot and a signed exponent)
_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9][0-9_]*(?:\.[0-9_]*)?|\.[0-9_]+)[eE][-+]?[0-9]+$"),
    list("-+0123456789."),
)


def parse_yaml(text: str, name: str = "<yaml>") -> Any:
    """YAML text → data, with the limits of ``load_yaml`` (ConfigError naming ``name``)."""
    file = _short_file(name)
    if len(text) > MAX_BYTES:
        raise ConfigError(f"{file}: larger than {MAX_BYTES // 1024} KiB: refused")
    if text.startswith("\ufeff"):
        text = text[1:]
    try:
        text.encode("utf-8")
    except UnicodeEncodeError as e:  # lone surrogates: only a caller's str can hold them
        mark = _position_mark(text, e.start, in_bytes=False)
        raise ConfigError(f"{file}: {_mark(mark)}not valid text: a lone surrogate {text[e.start]!r}") from None
    loader = None
    try:
        _check_structure(text)
        loader = _Loader(text)
        return loader.get_single_data()
    except _Refused as e:
        raise ConfigError(f"{file}: {_mark(e.problem_mark)}{e.problem}") from None
    except yaml.reader.ReaderError as e:
        mark = _position_mark(text, e.position, e.name == "<unicode string>" and yaml.__with_libyaml__)
        raise ConfigError(f"{file}: {_mark(mark)}not valid YAML: unacceptable character #x{e.character:04x}") from None
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        problem = getattr(e, "problem", None) or str(e)
        raise ConfigError(f"{file}: {_mark(mark)}not valid YAML: {problem}") from None
    except RecursionError:  # pragma: no cover - MAX_DEPTH stops nesting long before this
        raise ConfigError(f"{file}: nested too deeply") from None
    finally:
        if loader is not None:
            loader.dispose()


def read_regular_file(path: str | Path, limit: int = MAX_BYTES) -> bytes:
    """At most ``limit + 1`` bytes of a regular file. Anything else — a FIFO, a device, a socket, a
    directory — is refused without waiting on it: opened non-blocking, checked with fstat."""
    name = _short_file(str(path))
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)
    except OSError as e:
        raise ConfigError(f"{name}: cannot read: {e.strerror or e}") from None
    try:
        mode = os.fstat(fd).st_mode
        if not stat.S_ISREG(mode):
            raise ConfigError(f"{name}: not a regular file ({_file_kind(mode)}): only a file is read")
        chunks, left = [], limit + 1
        while left > 0:
            chunk = os.read(fd, min(left, 1 << 16))
            if not chunk:
                break
            chunks.append(chunk)
            left -= len(chunk)
        return b"".join(chunks)
    except OSError as e:
        raise ConfigError(f"{name}: cannot read: {e.strerror or e}") from None
    finally:
        os.close(fd)


def _file_kind(mode: int) -> str:
    for test, kind in ((stat.S_ISFIFO, "a FIFO"), (stat.S_ISDIR, "a directory"), (stat.S_ISCHR, "a character device"),
                       (stat.S_ISBLK, "a block device"), (stat.S_ISSOCK, "a socket")):
        if test(mode):
            return kind
    return "not a file"


def load_yaml(path: str | Path) -> Any:
    """Read one YAML file strictly (see the module doc); ConfigError naming the file if not."""
    return parse_yaml_bytes(read_regular_file(path), str(path))


def parse_yaml_bytes(data: bytes, name: str = "<yaml>") -> Any:
    """YAML bytes (UTF-8, at most ``MAX_BYTES``) → data, as ``load_yaml`` reads a file."""
    file = _short_file(name)
    if len(data) > MAX_BYTES:
        raise ConfigError(f"{file}: larger than {MAX_BYTES // 1024} KiB: refused")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as e:
        line = data.count(b"\n", 0, e.start) + 1
        column = e.start - (data.rfind(b"\n", 0, e.start) + 1) + 1
        raise ConfigError(f"{file}: line {line}, column {column}: not UTF-8 text "
                          f"(byte 0x{data[e.start]:02x})") from None
    return parse_yaml(text, name)


class _Mark:
    def __init__(self, line: int, column: int):
        self.line, self.column = line, column


def _position_mark(text: str, position: int, in_bytes: bool) -> _Mark:
    data: Any = text.encode("utf-8", "replace") if in_bytes else text  # libyaml counts UTF-8 bytes
    nl = b"\n" if in_bytes else "\n"
    return _Mark(data.count(nl, 0, position), position - (data.rfind(nl, 0, position) + 1))


def _mark(mark: Any) -> str:
    return f"line {mark.line + 1}, column {mark.column + 1}: " if mark is not None else ""
