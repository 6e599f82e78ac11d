"""Files that ship with plc-ctrl (robot configs, tasks, scenarios), found from the installed
package — never from the working directory, so every default works from anywhere."""

from __future__ import annotations

from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]  # the source tree `make demo` installs (pip install -e)


def shipped(relative: str) -> Path:
    """``shipped("config/bench_single_unit.yaml")`` → that file of the installed tree."""
    return ROOT / relative
