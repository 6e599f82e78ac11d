"""CAN bus budget: worst-case bus load of a robot config, from the DBC's frame sizes.

Pure functions over a ``RobotConfig`` (no I/O); ``plc busload`` is plc_ctrl/commands/busload.py.

Periodic traffic per node, as the controller and the nodes send it:

- a setpoint frame every control tick (``control_rate_hz``): TendonSetpoint to each tendon node,
  ShaftSetpoint to each shaft node;
- a status frame at ``bus.status_rate_hz``: TendonStatus / ShaftStatus;
- a Heartbeat at ``bus.heartbeat_rate_hz`` from every node.

Event-driven frames (EStop, NodeCommand, ParamRequest/ParamResponse, Identify) are listed with
zero rate: they are rare, bounded by the host, and live in the headroom the 50 % limit leaves.

Each frame is costed at its worst-case length on the wire: a classical CAN 2.0A data frame with
``DLC`` data bytes is ``47 + 8·DLC`` bits unstuffed, of which the ``34 + 8·DLC`` from start of
frame to the end of the CRC are subject to bit stuffing, which adds at most
``floor((34 + 8·DLC − 1) / 4)`` bits (135 bits for DLC 8). The interframe space is included.

The config loader refuses a config over ``BUDGET_LIMIT`` (50 %) of the bitrate: see
``check_bus_budget``. The budget takes any object shaped like a ``RobotConfig`` (``path``,
``control_rate_hz``, ``bus``, ``chains``) and does not import the loader; only the CLI does.
"""

from __future__ import annotations

from typing import Any

import firmware_protocol as fp
from plc_ctrl.reader import ConfigError

BUDGET_LIMIT = 0.5  # fraction of the bitrate

# message → (node kind it concerns, which rate drives it); None: event-driven
_PERIODIC: dict[str, tuple[str, str] | None] = {
    "EStop": None,
    "NodeCommand": None,
    "TendonSetpoint": ("tendon", "control"),
    "ShaftSetpoint": ("shaft", "control"),
    "TendonStatus": ("tendon", "status"),
    "ShaftStatus": ("shaft", "status"),
    "ParamRequest": None,
    "ParamResponse": None,
    "Heartbeat": ("all", "heartbeat"),
    "Identify": None,
}


def worst_case_bits(dlc: int) -> int:
    """Worst-case bits on the wire of a classical CAN standard (11-bit id) data frame.

    ``47 + 8·dlc`` bits (SOF, arbitration, control, data, CRC, delimiters, ACK, EOF and the
    3-bit interframe space), plus at most ``floor((34 + 8·dlc − 1) / 4)`` stuff bits over the
    ``34 + 8·dlc`` stuffed bits (SOF through CRC). ``worst_case_bits(8) == 135``.
    """
    if isinstance(dlc, bool) or not isinstance(dlc, int) or not 0 <= dlc <= 8:
        raise ValueError(f"classical CAN DLC must be an integer in [0, 8], got {dlc!r}")
    stuffed = 34 + 8 * dlc
    return 47 + 8 * dlc + (stuffed - 1) // 4


def bus_load(cfg: Any) -> dict[str, Any]:
    """Frames and worst-case bits per second of ``cfg``'s periodic traffic.

    Returns ``{"config", "bitrate", "frames_per_s", "bits_per_s", "utilization", "limit", "ok",
    "messages": [...]}`` with ``utilization`` a fraction of the bitrate, and one entry per DBC
    message: ``name, dlc, bits_per_frame, nodes, rate_hz, frames_per_s, bits_per_s, utilization``
    (``rate_hz`` is ``None`` for event-driven messages).
    """
    missing = set(fp.message_names()) - set(_PERIODIC)
    if missing:  # a new DBC message must be classified here before the budget means anything
        raise RuntimeError(f"busload: no rate rule for DBC message(s) {sorted(missing)}")
    n_tendon = sum(len(c.groups) for c in cfg.chains)
    n_shaft = len(cfg.chains)
    nodes = {"tendon": n_tendon, "shaft": n_shaft, "all": n_tendon + n_shaft}
    rates = {"control": cfg.control_rate_hz, "status": cfg.bus.status_rate_hz,
             "heartbeat": cfg.bus.heartbeat_rate_hz}
    bitrate = cfg.bus.bitrate
    rows = []
    for name in fp.message_names():
        dlc = fp.message_length(name)
        bits = worst_case_bits(dlc)
        rule = _PERIODIC[name]
        if rule is None:
            n, rate = 0, None
            fps = 0.0
        else:
            n, rate = nodes[rule[0]], float(rates[rule[1]])
            fps = n * rate
        rows.append({
            "name": name,
            "dlc": dlc,
            "bits_per_frame": bits,
            "nodes": n,
            "rate_hz": rate,
            "frames_per_s": fps,
            "bits_per_s": fps * bits,
            "utilization": fps * bits / bitrate,
        })
    fps_total = sum(r["frames_per_s"] for r in rows)
    bps_total = sum(r["bits_per_s"] for r in rows)
    util = bps_total / bitrate
    return {
        "config": cfg.path,
        "bitrate": bitrate,
        "frames_per_s": fps_total,
        "bits_per_s": bps_total,
        "utilization": util,
        "limit": BUDGET_LIMIT,
        "ok": util <= BUDGET_LIMIT,
        "messages": rows,
    }


def percent(x: float) -> str:
    return f"{100.0 * x:.1f} %"


def check_bus_budget(cfg: Any, limit: float = BUDGET_LIMIT) -> None:
    """Raise ConfigError if ``cfg``'s worst-case periodic traffic exceeds ``limit`` of the bitrate."""
    load = bus_load(cfg)
    if load["utilization"] > limit:
        top = sorted((r for r in load["messages"] if r["frames_per_s"]), key=lambda r: -r["bits_per_s"])[:3]
        parts = ", ".join(f"{r['name']} {r['nodes']}×{r['rate_hz']:g} Hz = {percent(r['utilization'])}" for r in top)
        raise ConfigError(
            f"{cfg.path}: bus: over budget: {percent(load['utilization'])} of {load['bitrate']} bit/s "
            f"(limit {100 * limit:g} %); largest: {parts}"
        )


def format_table(load: dict[str, Any]) -> str:
    head = f"{'message':<15} {'dlc':>3} {'bits':>4} {'nodes':>5} {'rate_hz':>8} {'frames/s':>9} {'bit/s':>9} {'load':>7}"
    lines = [f"{load['config']}: {load['bitrate']} bit/s, worst-case stuffed frames", head]
    for r in load["messages"]:
        rate = "event" if r["rate_hz"] is None else f"{r['rate_hz']:g}"
        lines.append(f"{r['name']:<15} {r['dlc']:>3} {r['bits_per_frame']:>4} {r['nodes']:>5} {rate:>8} "
                     f"{r['frames_per_s']:>9g} {r['bits_per_s']:>9g} {percent(r['utilization']):>7}")
    verdict = "ok" if load["ok"] else "OVER BUDGET"
    lines.append(f"{'total':<15} {'':>3} {'':>4} {'':>5} {'':>8} {load['frames_per_s']:>9g} "
                 f"{load['bits_per_s']:>9g} {percent(load['utilization']):>7}  "
                 f"(limit {100 * load['limit']:g} %: {verdict})")
    return "\n".join(lines)


def budget_markdown(configs: list[Any]) -> str:
    """One Markdown table row per config (docs/protocol.md's budget table; tools/gen_docs.py)."""
    lines = [
        "| config | tendon + shaft nodes | control Hz | status Hz | heartbeat Hz | bit/s | frames/s | worst-case bit/s | load |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for cfg in configs:
        load = bus_load(cfg)
        n_tendon = sum(len(c.groups) for c in cfg.chains)
        lines.append(
            f"| `{cfg.path}` | {n_tendon} + {len(cfg.chains)} | {cfg.control_rate_hz:g} | {cfg.bus.status_rate_hz:g} "
            f"| {cfg.bus.heartbeat_rate_hz:g} | {cfg.bus.bitrate} | {load['frames_per_s']:g} "
            f"| {load['bits_per_s']:g} | {percent(load['utilization'])} |"
        )
    return "\n".join(lines)
