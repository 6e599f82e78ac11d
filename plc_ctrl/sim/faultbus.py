"""Fault injection: a python-can bus wrapper that drops, delays, duplicates, reorders and corrupts
frames, silences nodes and goes bus-off — seeded and deterministic.

``FaultBus(inner, faults, seed=..., clock=...)`` wraps any ``can.BusABC`` (tests: the ``virtual``
interface) and applies ``faults`` to the frames it sends (direction ``tx``) and receives (``rx``).
Faults are small frozen dataclasses:

==============  =================================================================================
``Drop``        the frame is lost
``Delay``       the frame is held back ``steps`` of this bus's own send (tx) / recv (rx) calls —
                that is frames, not control ticks: the host sends and drains several per tick — or
                ``seconds`` of the supplied clock; it is released at the start of the first call
                at or after that point (``pump()`` releases due tx frames between calls)
``Duplicate``   ``copies`` extra copies go out right after the frame
``Reorder``     the frame is held back until ``after`` later frames in the same direction have
                passed, then goes out right behind them
``Corrupt``     ``length`` (if given) truncates or zero-pads the payload, then ``bits`` distinct
                payload bits are flipped
``Silence``     every frame to or from ``node_id`` (``can_id & 0x7F == node_id``) is lost; the
                broadcast EStop is never silenced
``BusOff``      ``send`` raises ``can.CanOperationError``, ``recv`` returns ``None``; frames on the
                bus meanwhile, and frames held by this wrapper that fall due, are lost
==============  =================================================================================

Selective faults (all but ``Silence`` and ``BusOff``) take ``match`` — ``None`` (every frame), an
arbitration id, a collection of ids, or a predicate ``f(can_id) -> bool`` (``by_message`` builds
one from a DBC message name) — and ``rate``, the probability that a matching frame is hit. Every
fault has a window ``[start_s, end_s)`` on the supplied ``clock`` (a callable returning seconds,
e.g. the simulator's virtual clock; a window other than the default ``[0, inf)`` needs one) and a
``direction``: ``"tx"``, ``"rx"`` or ``"both"``.

A frame meets the faults in a fixed order of kind — bus-off, silence, drop, corrupt, duplicate,
delay, reorder — and faults of one kind in list order; the first delay or reorder that hits holds
it. Each fault draws from its own random generator, spawned from ``seed`` (one draw per matching
frame that reaches it inside its window): the same faults, seed, clock readings and frames give
the same output frames and ``events``.

Scenario files (YAML) name faults for tests — "this fault at this time → this effect"::

    description: rear tendon node drops out for 200 ms
    seed: 7
    faults:
      - {kind: silence, node: 1, start_s: 1.0, end_s: 1.2}
      - {kind: drop, message: TendonStatus, node: 3, rate: 0.5, direction: rx}
      - {kind: delay, id: 0x102, steps: 2}
      - {kind: corrupt, message: Heartbeat, bits: 3, start_s: 2.0}
      - {kind: bus_off, start_s: 5.0, end_s: 5.5}

Keys: ``kind`` (drop, delay, duplicate, reorder, corrupt, silence, bus_off), ``start_s``,
``end_s``, ``direction``; for the selective kinds ``rate`` and either ``id`` (one id or a list) or
``message`` and/or ``node`` (one node's frame of a message, a message on every node, or every
frame of a node); ``steps`` or ``seconds`` (delay), ``copies``, ``after``, ``bits``, ``length``;
``node`` (silence). ``load_scenario(path)`` validates strictly (unknown keys, wrong types and ranges are errors naming
``file: faults[i].key``) and returns a ``Scenario``; ``FaultBus.from_scenario`` applies it.
"""

from __future__ import annotations

import math
import time
from collections import Counter, deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Optional, Union

import can
import numpy as np

import firmware_protocol as fp
from plc_ctrl.reader import ConfigError, load_yaml
from plc_ctrl.reader import Reader as _Reader

IdMatch = Union[None, int, Iterable[int], Callable[[int], bool]]
Clock = Callable[[], float]

DIRECTIONS = ("tx", "rx", "both")


# ---------------------------------------------------------------------------------------------
# fault descriptions


def _check_window(f: "_Fault") -> None:
    if not (math.isfinite(f.start_s) and f.start_s >= 0):
        raise ValueError(f"{type(f).__name__}: start_s must be finite and >= 0, got {f.start_s}")
    if not f.end_s > f.start_s:
        raise ValueError(f"{type(f).__name__}: end_s must be after start_s ({f.start_s}), got {f.end_s}")
    if f.direction not in DIRECTIONS:
        raise ValueError(f"{type(f).__name__}: direction must be one of {DIRECTIONS}, got {f.direction!r}")


@dataclass(frozen=True, kw_only=True)
class _Fault:
    start_s: float = 0.0
    end_s: float = math.inf
    direction: str = "both"

    def __post_init__(self) -> None:
        _check_window(self)

    @property
    def timed(self) -> bool:
        return self.start_s != 0.0 or self.end_s != math.inf


@dataclass(frozen=True, kw_only=True)
class _Selective(_Fault):
    match: IdMatch = None
    rate: float = 1.0

    def __post_init__(self) -> None:
        super().__post_init__()
        if not 0.0 <= self.rate <= 1.0:
            raise ValueError(f"{type(self).__name__}: rate must be in [0, 1], got {self.rate}")


@dataclass(frozen=True, kw_only=True)
class Drop(_Selective):
    pass


@dataclass(frozen=True, kw_only=True)
class Delay(_Selective):
    steps: Optional[int] = None  # own send/recv calls
    seconds: Optional[float] = None  # on the supplied clock

    def __post_init__(self) -> None:
        super().__post_init__()
        if (self.steps is None) == (self.seconds is None):
            raise ValueError("Delay: give exactly one of steps and seconds")
        if self.steps is not None and (isinstance(self.steps, bool) or not isinstance(self.steps, int) or self.steps < 1):
            raise ValueError(f"Delay: steps must be an integer >= 1, got {self.steps!r}")
        if self.seconds is not None and not (math.isfinite(self.seconds) and self.seconds > 0):
            raise ValueError(f"Delay: seconds must be > 0, got {self.seconds!r}")


@dataclass(frozen=True, kw_only=True)
class Duplicate(_Selective):
    copies: int = 1

    def __post_init__(self) -> None:
        super().__post_init__()
        if isinstance(self.copies, bool) or not isinstance(self.copies, int) or self.copies < 1:
            raise ValueError(f"Duplicate: copies must be an integer >= 1, got {self.copies!r}")


@dataclass(frozen=True, kw_only=True)
class Reorder(_Selective):
    after: int = 1  # later frames that overtake it

    def __post_init__(self) -> None:
        super().__post_init__()
        if isinstance(self.after, bool) or not isinstance(self.after, int) or self.after < 1:
            raise ValueError(f"Reorder: after must be an integer >= 1, got {self.after!r}")


@dataclass(frozen=True, kw_only=True)
class Corrupt(_Selective):
    bits: int = 1  # distinct payload bits flipped
    length: Optional[int] = None  # new DLC (truncate / zero-pad), before the flips

    def __post_init__(self) -> None:
        super().__post_init__()
        if isinstance(self.bits, bool) or not isinstance(self.bits, int) or self.bits < 0:
            raise ValueError(f"Corrupt: bits must be an integer >= 0, got {self.bits!r}")
        if self.length is not None and (isinstance(self.length, bool) or not isinstance(self.length, int)
                                        or not 0 <= self.length <= 8):
            raise ValueError(f"Corrupt: length must be an integer in [0, 8], got {self.length!r}")


@dataclass(frozen=True, kw_only=True)
class Silence(_Fault):
    node_id: int

    def __post_init__(self) -> None:
        super().__post_init__()
        if isinstance(self.node_id, bool) or not isinstance(self.node_id, int) or not 1 <= self.node_id <= fp.NODE_ID_MASK:
            raise ValueError(f"Silence: node_id must be in [1, {fp.NODE_ID_MASK}], got {self.node_id!r}")


@dataclass(frozen=True, kw_only=True)
class BusOff(_Fault):
    def __post_init__(self) -> None:
        super().__post_init__()
        if self.direction != "both":
            raise ValueError("BusOff: a bus-off controller neither sends nor receives; direction must be 'both'")


Fault = Union[Drop, Delay, Duplicate, Reorder, Corrupt, Silence, BusOff]

_STAGES: tuple[type, ...] = (BusOff, Silence, Drop, Corrupt, Duplicate, Delay, Reorder)


def by_message(name: str, node_id: Optional[int] = None) -> Callable[[int], bool]:
    """Predicate for a DBC message: one node's frame id, or (``node_id`` None) every node's."""
    if node_id is not None or fp.is_broadcast(name):
        can_id = fp.frame_id(name, node_id or 0)
        pred = lambda i: i == can_id  # noqa: E731
    else:
        base = fp.base_id(name)
        pred = lambda i: (i & ~fp.NODE_ID_MASK) == base and (i & fp.NODE_ID_MASK) != 0  # noqa: E731
    pred.__name__ = f"by_message({name!r}, {node_id!r})"
    return pred


def by_node(node_id: int) -> Callable[[int], bool]:
    """Predicate for every frame to or from one node (never the broadcast EStop)."""
    pred = lambda i: (i & fp.NODE_ID_MASK) == node_id and i not in fp.BROADCAST_IDS  # noqa: E731
    pred.__name__ = f"by_node({node_id})"
    return pred


def _matcher(m: IdMatch) -> Callable[[int], bool]:
    if m is None:
        return lambda i: True
    if callable(m):
        return m
    if isinstance(m, bool):
        raise TypeError(f"match must be an id, ids, a predicate or None, got {m!r}")
    if isinstance(m, int):
        return lambda i: i == m
    ids = frozenset(m)
    if not all(isinstance(i, int) and not isinstance(i, bool) for i in ids):
        raise TypeError(f"match ids must be integers, got {sorted(ids, key=str)!r}")
    return lambda i: i in ids


# ---------------------------------------------------------------------------------------------
# the bus


@dataclass(frozen=True)
class FaultEvent:
    """One thing a fault did to one frame: what the tests read."""

    t_s: Optional[float]  # clock reading (None without a clock)
    direction: str  # "tx" or "rx"
    call: int  # this bus's own send/recv call count in that direction
    kind: str  # dropped, silenced, corrupted, duplicated, delayed, reordered, released, bus_off, lost_bus_off
    can_id: int
    fault: int  # index into FaultBus.faults, -1 for a release


@dataclass(eq=False)  # identity: two held copies of one frame are two items
class _Held:
    msg: can.Message
    copies: int
    release_call: Optional[int] = None
    release_time: Optional[float] = None
    after: Optional[int] = None


@dataclass
class _Path:
    name: str
    calls: int = 0
    held: list[_Held] = field(default_factory=list)
    ready: deque = field(default_factory=deque)  # rx only: frames waiting to be returned


class FaultBus(can.BusABC):
    """A ``can.BusABC`` that applies ``faults`` to the frames going through ``inner``."""

    def __init__(self, inner: can.BusABC, faults: Iterable[Fault] = (), *, seed: int = 0,
                 clock: Optional[Clock] = None, shutdown_inner: bool = True, max_events: int = 100_000,
                 channel: Any = None, **kwargs: Any):
        self.inner = inner
        self.faults: tuple[Fault, ...] = tuple(faults)
        for i, f in enumerate(self.faults):
            if not isinstance(f, _STAGES):
                raise TypeError(f"faults[{i}]: not a fault: {f!r}")
            if clock is None and (f.timed or (isinstance(f, Delay) and f.seconds is not None)):
                raise ValueError(f"faults[{i}] ({type(f).__name__}) uses time; FaultBus needs a clock")
        self.seed = seed
        self._clock = clock
        self._shutdown_inner = shutdown_inner
        children = np.random.SeedSequence(seed).spawn(len(self.faults))
        self._rngs = [np.random.default_rng(c) for c in children]
        self._match = [_matcher(f.match) if isinstance(f, _Selective) else None for f in self.faults]
        self._by_stage = {k: [i for i, f in enumerate(self.faults) if type(f) is k] for k in _STAGES}
        self._tx = _Path("tx")
        self._rx = _Path("rx")
        self.stats: Counter[str] = Counter()
        self.events: deque[FaultEvent] = deque(maxlen=max_events)
        self.channel_info = f"FaultBus({getattr(inner, 'channel_info', inner)!s})"
        super().__init__(channel=channel if channel is not None else self.channel_info, **kwargs)

    @classmethod
    def from_scenario(cls, inner: can.BusABC, scenario: "Scenario", *, clock: Optional[Clock] = None,
                      **kwargs: Any) -> "FaultBus":
        return cls(inner, scenario.faults, seed=scenario.seed, clock=clock, **kwargs)

    # -- time and state ------------------------------------------------------------------------

    def _now(self) -> Optional[float]:
        return None if self._clock is None else float(self._clock())

    @staticmethod
    def _active(f: _Fault, now: Optional[float], direction: str) -> bool:
        if f.direction != "both" and f.direction != direction:
            return False
        if now is None:
            return not f.timed
        return f.start_s <= now < f.end_s

    def _bus_off_fault(self, now: Optional[float]) -> int:
        """Index of the active BusOff fault, or -1."""
        for i in self._by_stage[BusOff]:
            if self._active(self.faults[i], now, "tx"):
                return i
        return -1

    def bus_off(self) -> bool:
        """Is a BusOff fault active now?"""
        return self._bus_off_fault(self._now()) >= 0

    @property
    def state(self) -> can.BusState:
        return can.BusState.ERROR if self.bus_off() else can.BusState.ACTIVE

    @state.setter
    def state(self, new_state: can.BusState) -> None:
        raise NotImplementedError("FaultBus state follows its BusOff faults")

    def held(self, direction: str) -> int:
        """Frames this wrapper holds back in ``direction`` (``"tx"`` or ``"rx"``)."""
        return len(self._path(direction).held)

    def _path(self, direction: str) -> _Path:
        if direction == "tx":
            return self._tx
        if direction == "rx":
            return self._rx
        raise ValueError(f"direction must be 'tx' or 'rx', got {direction!r}")

    def _event(self, path: _Path, now: Optional[float], kind: str, can_id: int, fault: int) -> None:
        self.stats[kind] += 1
        self.events.append(FaultEvent(now, path.name, path.calls, kind, can_id, fault))

    # -- the pipeline --------------------------------------------------------------------------

    def _hits(self, i: int, now: Optional[float], path: _Path, can_id: int) -> bool:
        f = self.faults[i]
        if not self._active(f, now, path.name) or not self._match[i](can_id):
            return False
        return bool(self._rngs[i].random() < f.rate)

    def _corrupt(self, i: int, msg: can.Message) -> can.Message:
        f: Corrupt = self.faults[i]  # type: ignore[assignment]
        data = bytearray(msg.data)
        if f.length is not None:
            data = data[: f.length] + bytearray(max(0, f.length - len(data)))
        nbits = len(data) * 8
        k = min(f.bits, nbits)
        if k:
            for b in self._rngs[i].choice(nbits, size=k, replace=False):
                data[int(b) // 8] ^= 1 << (int(b) % 8)
        return _copy(msg, bytes(data))

    def _process(self, path: _Path, msg: can.Message, now: Optional[float]) -> None:
        """One frame arriving in ``path``: lose it, hold it, or pass it on (with its copies)."""
        cid = msg.arbitration_id
        for i in self._by_stage[Silence]:
            f: Silence = self.faults[i]  # type: ignore[assignment]
            if self._active(f, now, path.name) and cid not in fp.BROADCAST_IDS and (cid & fp.NODE_ID_MASK) == f.node_id:
                self._event(path, now, "silenced", cid, i)
                return
        for i in self._by_stage[Drop]:
            if self._hits(i, now, path, cid):
                self._event(path, now, "dropped", cid, i)
                return
        for i in self._by_stage[Corrupt]:
            if self._hits(i, now, path, cid):
                msg = self._corrupt(i, msg)
                self._event(path, now, "corrupted", cid, i)
        copies = 0
        for i in self._by_stage[Duplicate]:
            if self._hits(i, now, path, cid):
                copies += self.faults[i].copies  # type: ignore[union-attr]
                self._event(path, now, "duplicated", cid, i)
        for i in self._by_stage[Delay]:
            if self._hits(i, now, path, cid):
                f: Delay = self.faults[i]  # type: ignore[no-redef]
                if f.steps is not None:
                    path.held.append(_Held(msg, copies, release_call=path.calls + f.steps))
                else:
                    path.held.append(_Held(msg, copies, release_time=now + f.seconds))
                self._event(path, now, "delayed", cid, i)
                return
        for i in self._by_stage[Reorder]:
            if self._hits(i, now, path, cid):
                path.held.append(_Held(msg, copies, after=self.faults[i].after))  # type: ignore[union-attr]
                self._event(path, now, "reordered", cid, i)
                return
        self._emit(path, msg, copies, now)

    def _emit(self, path: _Path, msg: can.Message, copies: int, now: Optional[float],
              timeout: Optional[float] = None) -> None:
        for k in range(copies + 1):
            out = msg if k == 0 else _copy(msg, bytes(msg.data))
            if path is self._tx:
                self.inner.send(out, timeout)
            else:
                path.ready.append(out)
            self._passed(path, now, timeout)

    def _passed(self, path: _Path, now: Optional[float], timeout: Optional[float]) -> None:
        """A frame went out in ``path``: reordered frames waiting behind it count down."""
        due = []
        for h in path.held:
            if h.after is not None:
                h.after -= 1
                if h.after <= 0:
                    due.append(h)
        if not due:
            return
        path.held = [h for h in path.held if h not in due]
        for h in due:
            self._event(path, now, "released", h.msg.arbitration_id, -1)
            self._emit(path, h.msg, h.copies, now, timeout)

    def _due(self, path: _Path, now: Optional[float]) -> list[_Held]:
        due = [h for h in path.held
               if (h.release_call is not None and path.calls >= h.release_call)
               or (h.release_time is not None and now is not None and now >= h.release_time)]
        if due:
            path.held = [h for h in path.held if h not in due]
        return due

    def _release_due(self, path: _Path, now: Optional[float], timeout: Optional[float] = None) -> None:
        for h in self._due(path, now):
            self._event(path, now, "released", h.msg.arbitration_id, -1)
            self._emit(path, h.msg, h.copies, now, timeout)

    def _lose_due(self, path: _Path, now: Optional[float]) -> None:
        for h in self._due(path, now):
            self._event(path, now, "lost_bus_off", h.msg.arbitration_id, -1)

    # -- BusABC --------------------------------------------------------------------------------

    def send(self, msg: can.Message, timeout: Optional[float] = None) -> None:
        now = self._now()
        path = self._tx
        path.calls += 1
        off = self._bus_off_fault(now)
        if off >= 0:
            self._lose_due(path, now)
            self._event(path, now, "bus_off", msg.arbitration_id, off)
            raise can.CanOperationError("bus-off (fault injection): frame not sent")
        self._release_due(path, now, timeout)
        self._process(path, msg, now)

    def recv(self, timeout: Optional[float] = None) -> Optional[can.Message]:
        """One call: a due or waiting frame if there is one, else the next frame from ``inner``
        that passes the faults (and this bus's filters), waiting at most ``timeout``.

        ``recv`` itself is overridden (not ``_recv_internal``) so that one call is one step of
        the ``Delay(steps=...)`` count, whatever the filters and timeouts do."""
        now = self._now()
        path = self._rx
        path.calls += 1
        deadline = None if timeout is None else time.monotonic() + timeout
        off = self._bus_off_fault(now)
        if off >= 0:
            self._lose_due(path, now)
            while path.ready:
                self._event(path, now, "lost_bus_off", path.ready.popleft().arbitration_id, -1)
            m = self.inner.recv(timeout)
            while m is not None:
                self._event(path, now, "bus_off", m.arbitration_id, off)
                m = self.inner.recv(0)
            return None
        self._release_due(path, now)
        while True:
            while path.ready:
                m = path.ready.popleft()
                if self._matches_filters(m):
                    return m
            left = None if deadline is None else max(0.0, deadline - time.monotonic())
            m = self.inner.recv(left)
            if m is None:
                return None
            self._process(path, m, now)

    def pump(self, timeout: Optional[float] = None) -> None:
        """Send tx frames whose delay has run out, without a send call (e.g. once per tick)."""
        now = self._now()
        if self._bus_off_fault(now) >= 0:
            self._lose_due(self._tx, now)
        else:
            self._release_due(self._tx, now, timeout)

    def flush(self, timeout: Optional[float] = None) -> None:
        """Let every held frame go now, in the order they were held (tx: sent; rx: received next)."""
        now = self._now()
        for path in (self._tx, self._rx):
            held, path.held = path.held, []
            for h in held:
                self._event(path, now, "released", h.msg.arbitration_id, -1)
                self._emit(path, h.msg, h.copies, now, timeout)

    def shutdown(self) -> None:
        super().shutdown()
        if self._shutdown_inner:
            self.inner.shutdown()


def _copy(msg: can.Message, data: bytes) -> can.Message:
    return can.Message(
        timestamp=msg.timestamp,
        arbitration_id=msg.arbitration_id,
        is_extended_id=msg.is_extended_id,
        is_remote_frame=msg.is_remote_frame,
        is_error_frame=msg.is_error_frame,
        channel=msg.channel,
        dlc=len(data),
        data=data,
        is_fd=msg.is_fd,
        is_rx=msg.is_rx,
        bitrate_switch=msg.bitrate_switch,
        error_state_indicator=msg.error_state_indicator,
        check=False,
    )


# ---------------------------------------------------------------------------------------------
# scenario files


@dataclass(frozen=True)
class Scenario:
    path: str
    seed: int
    faults: tuple[Fault, ...]
    description: str = ""


_KINDS: dict[str, type] = {
    "drop": Drop, "delay": Delay, "duplicate": Duplicate, "reorder": Reorder, "corrupt": Corrupt,
    "silence": Silence, "bus_off": BusOff,
}


def _read_window(r: _Reader, allow_direction: bool = True) -> dict[str, Any]:
    start = r.number("start_s", 0.0, lo=0)
    end = math.inf
    if r.has("end_s"):
        end = r.number("end_s", lo=0)
        if end <= start:
            r.fail(f"must be after start_s ({start:g}), got {end:g}", "end_s")
    out: dict[str, Any] = {"start_s": start, "end_s": end}
    if allow_direction:
        d = r.string("direction", "both")
        if d not in DIRECTIONS:
            r.fail(f"must be one of {', '.join(DIRECTIONS)}, got {d!r}", "direction")
        out["direction"] = d
    return out


def _read_match(r: _Reader) -> IdMatch:
    if r.has("id") and (r.has("message") or r.has("node")):
        r.fail("give either id or message/node, not both", "id")
    if r.has("id"):
        v = r.raw("id")
        ids = v if isinstance(v, list) else [v]
        if not ids:
            r.fail("must name at least one id", "id")
        for k, i in enumerate(ids):
            if isinstance(i, bool) or not isinstance(i, int) or not 0 <= i <= 0x7FF:
                where = f"id[{k}]" if isinstance(v, list) else "id"
                r.fail(f"must be an 11-bit identifier in [0, 0x7FF], got {i!r}", where)
        return ids[0] if not isinstance(v, list) else frozenset(ids)
    node = r.integer("node", None, lo=1, hi=fp.NODE_ID_MASK) if r.has("node") else None
    if r.has("message"):
        name = r.string("message")
        if name not in fp.message_names():
            r.fail(f"unknown DBC message {name!r} (known: {', '.join(fp.message_names())})", "message")
        if node is not None and fp.is_broadcast(name):
            r.fail(f"{name} is a broadcast frame; it takes no node", "node")
        return by_message(name, node)
    if node is not None:
        return by_node(node)
    return None


def parse_fault(r: _Reader) -> Fault:
    """One bus fault from a scenario entry (strict: errors name the file and key path)."""
    return _read_fault(r)


def _read_fault(r: _Reader) -> Fault:
    kind = r.string("kind")
    if kind not in _KINDS:
        r.fail(f"unknown fault kind {kind!r} (known: {', '.join(_KINDS)})", "kind")
    cls = _KINDS[kind]
    if cls is BusOff:
        args = _read_window(r, allow_direction=False)
    elif cls is Silence:
        args = _read_window(r)
        args["node_id"] = r.integer("node", lo=1, hi=fp.NODE_ID_MASK)
    else:
        args = _read_window(r)
        args["match"] = _read_match(r)
        args["rate"] = r.number("rate", 1.0, lo=0, hi=1)
        if cls is Delay:
            if r.has("steps") == r.has("seconds"):
                r.fail("give exactly one of steps and seconds", "steps")
            if r.has("steps"):
                args["steps"] = r.integer("steps", lo=1, hi=1_000_000)
            else:
                args["seconds"] = r.number("seconds", lo=0, lo_open=True, hi=3600)
        elif cls is Duplicate:
            args["copies"] = r.integer("copies", 1, lo=1, hi=100)
        elif cls is Reorder:
            args["after"] = r.integer("after", 1, lo=1, hi=1000)
        elif cls is Corrupt:
            args["bits"] = r.integer("bits", 1, lo=0, hi=64)
            if r.has("length"):
                args["length"] = r.integer("length", lo=0, hi=8)
    r.finish()
    try:
        return cls(**args)
    except ValueError as e:  # pragma: no cover - the reader checks everything the dataclasses do
        r.fail(str(e))
        raise


def parse_scenario(data: Any, path: str = "<scenario>") -> Scenario:
    r = _Reader(path, "", data)
    description = r.string("description", "") if r.has("description") else ""
    seed = r.integer("seed", 0, lo=0, hi=2**63 - 1)
    items = r.sequence("faults")
    faults = tuple(_read_fault(r.item("faults", i, f)) for i, f in enumerate(items))
    r.finish()
    return Scenario(path=path, seed=seed, faults=faults, description=description)


def load_scenario(path: str | Path) -> Scenario:
    """Read and strictly validate a scenario file; errors are ConfigError naming ``file: key``."""
    return parse_scenario(load_yaml(path), str(path))


__all__ = [
    "BusOff", "Corrupt", "Delay", "Drop", "Duplicate", "Fault", "FaultBus", "FaultEvent", "Reorder",
    "Scenario", "Silence", "by_message", "by_node", "load_scenario", "parse_fault", "parse_scenario", "ConfigError",
]
