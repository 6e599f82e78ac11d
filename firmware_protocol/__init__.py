"""The CAN contract with the firmware: a codec over the checked-in ``plc.dbc``.

``plc.dbc`` is the single source of frame layouts. Node-addressed messages carry the node id in
the low 7 bits of the 11-bit identifier (frame id = base id + node id); the DBC lists each
message at its base id.

``encode`` and ``decode`` run the codec ``tools/gen_codec.py`` generated from the DBC
(``_codec.py``: struct layouts, the same rounding, range checks and values as cantools, several
times faster). cantools loads the DBC and stays the reference: the tests hold the generated codec
to it, and when ``_codec.py`` was generated from another DBC (or is missing) encoding falls back to
cantools with a warning, never to a stale layout.
"""

from __future__ import annotations

import dataclasses
import enum
import hashlib
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cantools

PROTOCOL_VERSION = (1, 2)  # (major, minor): a node of another major version is refused
# 1.1: TendonSetpoint gained tension_n (appended, DLC 6 → 8) and mode TENSION
# 1.2: ShaftSetpoint gained torque_limit_nmm (appended, DLC 6 → 8) and mode TORQUE_LIMITED

DBC_PATH = Path(__file__).with_name("plc.dbc")
NODE_ID_BITS = 7
NODE_ID_MASK = (1 << NODE_ID_BITS) - 1


class ProtocolError(ValueError):
    """A frame that cannot be encoded or decoded; the host counts and logs it, never crashes."""


class NodeState(enum.IntEnum):
    BOOT = 0
    PRE_OPERATIONAL = 1
    OPERATIONAL = 2
    FAULT = 3


class NodeKind(enum.IntEnum):
    TENDON = 1
    SHAFT = 2


class Command(enum.IntEnum):
    ENABLE = 1
    DISABLE = 2
    CLEAR_FAULTS = 3
    IDENTIFY = 4  # the node answers with one Identify frame (reason REQUEST)


class Mode(enum.IntEnum):
    HOLD = 0
    POSITION = 1
    TENSION = 2  # tendon nodes only: regulate the load cell's tension to tension_n, up to position_mm
    TORQUE_LIMITED = 3  # shaft nodes only: toward angle_rad, never beyond torque_limit_nmm, no STALL there


class Fault(enum.IntFlag):
    NONE = 0
    WATCHDOG = 1 << 0
    ESTOP = 1 << 1
    OVER_TENSION = 1 << 2
    STALL = 1 << 3
    BAD_SETPOINT = 1 << 4
    INTERNAL = 1 << 5




class ParamId(enum.IntEnum):
    """ParamRequest/ParamResponse ``param_id``; the unit of ``value`` depends on it (PARAM_UNITS)."""

    MAX_TENSION = 1  # N, tendon nodes
    MAX_SPEED = 2  # mm/s on a tendon node, rad/s on a shaft node
    TORQUE_LIMIT = 3  # N·mm, shaft nodes
    WATCHDOG_TIMEOUT = 4  # s, every node


class ParamOp(enum.IntEnum):
    READ = 0
    WRITE = 1


class ParamStatus(enum.IntEnum):
    OK = 0
    UNKNOWN_PARAM = 1  # no such parameter on this node kind
    OUT_OF_RANGE = 2  # write refused: not positive, or beyond the node's hard limit
    DENIED = 3  # write refused: node not PRE_OPERATIONAL
    BAD_OP = 4


class IdentifyReason(enum.IntEnum):
    BOOT = 0
    REQUEST = 1


# (node kind, param) → unit of the ParamRequest/ParamResponse ``value`` signal; a pair not listed
# answers UNKNOWN_PARAM.
# The largest value a node accepts for each limit (a write beyond is OUT_OF_RANGE). The config
# loader holds configs to these, so a config never asks a node for what it will refuse.
NODE_HARD_LIMITS: dict[tuple[NodeKind, ParamId], float] = {
    (NodeKind.TENDON, ParamId.MAX_TENSION): 300.0,
    (NodeKind.TENDON, ParamId.MAX_SPEED): 100.0,
    (NodeKind.TENDON, ParamId.WATCHDOG_TIMEOUT): 10.0,
    (NodeKind.SHAFT, ParamId.MAX_SPEED): 20.0,  # ShaftStatus velocity carries ±20.47 rad/s
    (NodeKind.SHAFT, ParamId.TORQUE_LIMIT): 2000.0,  # ShaftStatus torque carries ±2047 N·mm
    (NodeKind.SHAFT, ParamId.WATCHDOG_TIMEOUT): 10.0,
}
TENDON_TRAVEL_MM = (-5.0, 50.0)  # the actuator positions a tendon node accepts

PARAM_UNITS: dict[tuple[NodeKind, ParamId], str] = {
    (NodeKind.TENDON, ParamId.MAX_TENSION): "N",
    (NodeKind.TENDON, ParamId.MAX_SPEED): "mm/s",
    (NodeKind.TENDON, ParamId.WATCHDOG_TIMEOUT): "s",
    (NodeKind.SHAFT, ParamId.MAX_SPEED): "rad/s",
    (NodeKind.SHAFT, ParamId.TORQUE_LIMIT): "N.mm",
    (NodeKind.SHAFT, ParamId.WATCHDOG_TIMEOUT): "s",
}


@dataclass(frozen=True, slots=True)
class Frame:
    """A raw CAN frame as the deterministic core sees it (no timestamps, no bus objects)."""

    can_id: int
    data: bytes

    def __repr__(self) -> str:
        return f"Frame(0x{self.can_id:03X}, {self.data.hex()})"


@dataclass(frozen=True, slots=True)
class Decoded:
    name: str
    node_id: int
    signals: dict[str, Any]


_db = cantools.database.load_file(str(DBC_PATH), strict=True)
_by_name = {m.name: m for m in _db.messages}
_by_base_id = {m.frame_id: m for m in _db.messages}
_base_id_by_name = {m.name: m.frame_id for m in _db.messages}
BROADCAST_IDS = frozenset({_by_name["EStop"].frame_id})

ESTOP_ID = _by_name["EStop"].frame_id


def _dbc_text_normalised(path: Path = DBC_PATH) -> bytes:
    # Line endings normalised to LF, so a CRLF checkout hashes like the repository's file.
    return path.read_bytes().replace(b"\r\n", b"\n").replace(b"\r", b"\n")


def dbc_hash(path: Path = DBC_PATH) -> str:
    """SHA-256 of the DBC text, first 8 hex digits: a node and the host must agree on it.

    The text is hashed with line endings normalised to LF. The hash is never stored in the DBC
    (the firmware gets it as ``PLC_DBC_HASH`` from ``c/plc_protocol_ids.h``, written by
    ``tools/gen_c.py``), so it is not circular.
    """
    return hashlib.sha256(_dbc_text_normalised(path)).hexdigest()[:8]


def dbc_hash_u32() -> int:
    """``dbc_hash()`` as the uint32 the Identify frame's ``dbc_hash`` signal carries."""
    return int(dbc_hash(), 16)


def check_protocol_version(node_id: int, major: int, minor: int) -> None:
    """Refuse a node of another major protocol version (from its Heartbeat or Identify)."""
    if major != PROTOCOL_VERSION[0]:
        raise ProtocolError(
            f"node {node_id} speaks protocol {major}.{minor}, the host speaks "
            f"{PROTOCOL_VERSION[0]}.{PROTOCOL_VERSION[1]}: major versions differ, node refused"
        )


def message_names() -> list[str]:
    return [m.name for m in _db.messages]


def message_length(name: str) -> int:
    return _by_name[name].length


def base_id(name: str) -> int:
    """The message's identifier with node id 0 (for EStop: its one broadcast id)."""
    return _by_name[name].frame_id


def is_broadcast(name: str) -> bool:
    return _by_name[name].frame_id in BROADCAST_IDS


def frame_id(name: str, node_id: int = 0) -> int:
    base = _base_id_by_name[name]
    if base in BROADCAST_IDS:
        if node_id:
            raise ProtocolError(f"{name} is a broadcast frame; it takes no node id (got {node_id})")
        return base
    if not 1 <= node_id <= NODE_ID_MASK:
        raise ProtocolError(f"{name}: node id must be in [1, {NODE_ID_MASK}], got {node_id}")
    return base | node_id


def split_id(can_id: int) -> tuple[str, int]:
    """Frame id → (message name, node id); unknown ids raise ProtocolError."""
    if can_id in BROADCAST_IDS:
        return _by_base_id[can_id].name, 0
    base = can_id & ~NODE_ID_MASK
    node = can_id & NODE_ID_MASK
    msg = _by_base_id.get(base)
    if msg is None or msg.frame_id in BROADCAST_IDS or node == 0:
        raise ProtocolError(f"unknown frame id 0x{can_id:03X}")
    return msg.name, node


def _encode_cantools(name: str, node_id: int = 0, **signals: Any) -> Frame:
    """``encode`` through cantools: the reference, and the fallback for a stale ``_codec.py``."""
    try:
        msg = _by_name[name]
    except KeyError:
        raise ProtocolError(f"unknown message {name!r}") from None
    can_id = frame_id(name, node_id)
    try:
        data = msg.encode(signals, scaling=True, strict=True)
    except Exception as e:  # EncodeError, KeyError, TypeError, OverflowError, …: all mean "bad signals"
        raise ProtocolError(f"cannot encode {name} for node {node_id}: {e}") from None
    return Frame(can_id, bytes(data))


def _check_frame(frame: Frame) -> tuple[str, int, Any]:
    """(name, node id, cantools message) of a frame whose id and payload length are right."""
    if not 0 <= frame.can_id <= 0x7FF:
        raise ProtocolError(f"frame id 0x{frame.can_id:X} is not an 11-bit identifier")
    name, node = split_id(frame.can_id)
    msg = _by_name[name]
    if len(frame.data) != msg.length:
        raise ProtocolError(
            f"{name} from node {node} (id 0x{frame.can_id:03X}): payload is {len(frame.data)} bytes, "
            f"expected {msg.length}"
        )
    return name, node, msg


def _decode_cantools(frame: Frame) -> Decoded:
    """``decode`` through cantools: the reference, and the fallback for a stale ``_codec.py``."""
    name, node, msg = _check_frame(frame)
    try:
        signals = msg.decode(frame.data, decode_choices=False, scaling=True)
    except Exception as e:  # cantools raises several kinds on garbage; all mean "bad frame"
        raise ProtocolError(f"{name} from node {node}: cannot decode {frame.data.hex()}: {e}") from None
    return Decoded(name, node, signals)


def _generated_codec_if_fresh(module: Any, want_hash: str) -> Any:
    """``module`` if it was generated from the DBC whose hash is ``want_hash``, else None.

    A stale codec would put another DBC's layout on the bus; cantools reads the DBC itself, so
    falling back to it keeps every frame right (only slower) where refusing to import would stop
    the robot, and the regenerator, for a file the tests already flag.
    """
    got = getattr(module, "DBC_HASH", None)
    if got == want_hash:
        return module
    warnings.warn(f"firmware_protocol/_codec.py was generated from another plc.dbc (hash {got}, the DBC's is "
                  f"{want_hash}): encoding through cantools; regenerate with python tools/gen_codec.py",
                  RuntimeWarning, stacklevel=2)
    return None


def _load_generated_codec() -> Any:
    try:
        from firmware_protocol import _codec
    except Exception as e:  # missing or broken: cantools still encodes every frame right
        warnings.warn(f"firmware_protocol/_codec.py unusable ({type(e).__name__}: {e}): encoding through "
                      "cantools; regenerate with python tools/gen_codec.py", RuntimeWarning, stacklevel=2)
        return None
    return _generated_codec_if_fresh(_codec, dbc_hash())


_generated = _load_generated_codec()
# name → (base id, broadcast?, signals dict → payload)
_encoders: dict[str, tuple[int, bool, Any]] = {
    m.name: (m.frame_id, m.frame_id in BROADCAST_IDS, _generated.MESSAGES[m.name][0]) for m in _db.messages
} if _generated else {}
# every valid frame id → (name, node id, payload length, payload → signals)
_by_frame_id: dict[int, tuple[str, int, int, Any]] = {}
if _generated:
    for _m in _db.messages:
        _unpack = _generated.MESSAGES[_m.name][1]
        _nodes = [0] if _m.frame_id in BROADCAST_IDS else range(1, NODE_ID_MASK + 1)
        _by_frame_id.update({_m.frame_id | n: (_m.name, n, _m.length, _unpack) for n in _nodes})


def _slot_setters(cls: type, names: tuple[str, ...]) -> tuple[Any, ...]:
    if tuple(f.name for f in dataclasses.fields(cls)) != names:
        raise RuntimeError(f"firmware_protocol: {cls.__name__}'s fields changed; update new_frame/_new_decoded")
    return tuple(getattr(cls, n).__set__ for n in names)


# A frozen dataclass's __init__ sets each field through object.__setattr__, which costs as much as
# the codec's own work; the hot path fills the slots directly (the same object, field for field).
_new_object = object.__new__
_set_can_id, _set_data = _slot_setters(Frame, ("can_id", "data"))
_set_name, _set_node_id, _set_signals = _slot_setters(Decoded, ("name", "node_id", "signals"))


def new_frame(can_id: int, data: bytes) -> Frame:
    """``Frame(can_id, data)`` without the dataclass's checks: for frames made in a hot path from
    bytes already known good (a setpoint whose counter byte alone changed)."""
    frame = _new_object(Frame)
    _set_can_id(frame, can_id)
    _set_data(frame, data)
    return frame


def _new_decoded(name: str, node_id: int, signals: dict[str, Any]) -> Decoded:
    decoded = _new_object(Decoded)
    _set_name(decoded, name)
    _set_node_id(decoded, node_id)
    _set_signals(decoded, signals)
    return decoded


def encode(name: str, node_id: int = 0, **signals: Any) -> Frame:
    try:
        base, broadcast, pack = _encoders[name]
    except KeyError:
        raise ProtocolError(f"unknown message {name!r}") from None
    if not broadcast and 1 <= node_id <= NODE_ID_MASK:
        can_id = base | node_id
    else:
        can_id = frame_id(name, node_id)  # a broadcast id, or the ProtocolError for a bad node id
    try:
        data = pack(signals)
    except ValueError as e:
        raise ProtocolError(f"cannot encode {name} for node {node_id}: {e}") from None
    return new_frame(can_id, data)


def decode(frame: Frame) -> Decoded:
    try:
        name, node, length, unpack = _by_frame_id[frame.can_id]
    except (KeyError, TypeError):
        _check_frame(frame)  # raises the ProtocolError that says why
        raise
    data = frame.data
    if len(data) != length:
        _check_frame(frame)
    return _new_decoded(name, node, unpack(data))


if _generated is None:
    encode, decode = _encode_cantools, _decode_cantools  # noqa: F811  (see _generated_codec_if_fresh)


class DecodeMemo:
    """``decode`` with the frames decoded so far remembered, by their id and payload. A held node's
    setpoints (and a still node's status frames) repeat: the same payload for each of the 256
    counter values. What it returns is shared between the repeats: read it, never change it.
    A frame that does not decode is not remembered (ProtocolError, every time)."""

    def __init__(self, kept: int = 4096):
        self._seen: dict[tuple[int, bytes], Decoded] = {}
        self._kept = kept

    def __call__(self, frame: Frame) -> Decoded:
        key = (frame.can_id, frame.data)
        msg = self._seen.get(key)
        if msg is None:
            msg = decode(frame)
            if len(self._seen) >= self._kept:
                self._seen.clear()
            self._seen[key] = msg
        return msg
