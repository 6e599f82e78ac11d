#!/usr/bin/env python3
"""Rewrite the generated parts of the docs: the bus-budget table of every shipped config in
docs/protocol.md, and the state-machine diagrams in docs/state_machine.md.

    python tools/gen_docs.py           # rewrite in place
    python tools/gen_docs.py --check   # exit 1 if anything is out of date

The table sits between ``<!-- busload:begin -->`` and ``<!-- busload:end -->``; the numbers come
from ``plc_ctrl.busload`` (tests/config/test_busload.py fails when they are stale). The diagrams come
from ``plc_ctrl.commands.diagram`` (tests/control/test_state_machine.py fails when they are stale).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from plc_ctrl.busload import budget_markdown  # noqa: E402
from plc_ctrl.config import load_config  # noqa: E402
from plc_ctrl.commands.diagram import render_doc  # noqa: E402

DOC = ROOT / "docs" / "protocol.md"
STATE_DOC = ROOT / "docs" / "state_machine.md"
BEGIN, END = "<!-- busload:begin -->", "<!-- busload:end -->"


def shipped_configs() -> list:
    """Every config/*.yaml, named by its path relative to the repository root."""
    return [dataclasses.replace(load_config(p), path=str(p.relative_to(ROOT)))
            for p in sorted((ROOT / "config").glob("*.yaml"))]


def render(doc_text: str) -> str:
    cfgs = shipped_configs()
    head, rest = doc_text.split(BEGIN, 1)
    _, tail = rest.split(END, 1)
    return f"{head}{BEGIN}\n{budget_markdown(cfgs)}\n{END}{tail}"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true")
    args = ap.parse_args(argv)
    stale = 0
    for doc, rewrite in ((DOC, render), (STATE_DOC, render_doc)):
        text = doc.read_text()
        new = rewrite(text)
        if args.check:
            if new != text:
                print(f"{doc}: generated part is stale (run tools/gen_docs.py)", file=sys.stderr)
                stale = 1
            continue
        doc.write_text(new)
        print(f"wrote {doc}")
    return stale


if __name__ == "__main__":
    sys.exit(main())
