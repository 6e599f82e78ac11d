#!/usr/bin/env python3
"""Benchmark: encode and decode of every message, cantools vs the generated codec. Prints JSON.

Both run in the same process on the same values, interleaved round by round so machine load hits
them alike: ``fp._encode_cantools``/``fp._decode_cantools`` (cantools' strict encode and scaled
decode, what ``firmware_protocol`` used before ``_codec.py``) against ``fp.encode``/``fp.decode``
(the generated codec). Figures are µs per call, the whole public call (frame id, checks,
``Frame``/``Decoded``) included: ``encode_us``/``decode_us`` the fastest round (the one machine
load disturbed least), ``*_median_us`` the median round. ``same_frames`` says whether both gave
the same bytes and values.

    python tools/bench_codec.py [--calls N] [--rounds R]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import cantools  # noqa: E402

import firmware_protocol as fp  # noqa: E402


def typical_values(msg) -> dict[str, float | int]:
    """A value per signal inside its range, off the resolution grid where there is a scale."""
    values: dict[str, float | int] = {}
    for s in msg.signals:
        c = s.conversion
        if c.scale == 1 and c.offset == 0:
            values[s.name] = min(int(s.maximum), 7)
        else:
            values[s.name] = 0.3 * s.maximum + 0.37 * c.scale
    return values


def per_call_us(fn, calls: int) -> float:
    t0 = time.perf_counter()
    for _ in range(calls):
        fn()
    return (time.perf_counter() - t0) / calls * 1e6


def bench_message(msg, calls: int, rounds: int) -> dict:
    name = msg.name
    node = 0 if fp.is_broadcast(name) else 5
    values = typical_values(msg)
    frame = fp.encode(name, node, **values)
    same = (frame == fp._encode_cantools(name, node, **values)
            and fp.decode(frame) == fp._decode_cantools(frame))
    impls = {
        "encode": {"cantools": lambda: fp._encode_cantools(name, node, **values),
                   "generated": lambda: fp.encode(name, node, **values)},
        "decode": {"cantools": lambda: fp._decode_cantools(frame), "generated": lambda: fp.decode(frame)},
    }
    times: dict[tuple[str, str], list[float]] = {(op, impl): [] for op, d in impls.items() for impl in d}
    for _ in range(rounds):
        for (op, impl), ts in times.items():
            ts.append(per_call_us(impls[op][impl], calls))
    out: dict = {"message": name, "same_frames": same}
    for op in impls:
        for key, pick in ((f"{op}_us", min), (f"{op}_median_us", statistics.median)):
            old, new = (pick(times[(op, i)]) for i in ("cantools", "generated"))
            out[key] = {"cantools": round(old, 2), "generated": round(new, 2), "speedup": round(old / new, 1)}
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--calls", type=int, default=500, help="calls per timing (default 500)")
    ap.add_argument("--rounds", type=int, default=15, help="interleaved timings per figure (default 15)")
    args = ap.parse_args(argv)
    results = [bench_message(m, args.calls, args.rounds) for m in fp._db.messages]
    print(json.dumps({"bench": "codec", "cantools_version": cantools.__version__,
                      "generated_codec_in_use": fp._generated is not None,
                      "calls": args.calls, "rounds": args.rounds, "results": results}, indent=2))
    return 0 if all(r["same_frames"] for r in results) else 1


if __name__ == "__main__":
    sys.exit(main())
