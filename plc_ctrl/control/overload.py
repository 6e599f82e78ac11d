"""The tendons' watch: health of every locked tendon, and overload from its tension.

Two status samples in a row are needed for anything (one sample is a spike): a locked group
below its engage tension has lost its tendon (snapped?); one above its maximum is a fault; one
stretched by a load while another joint of its chain is free is a fault (a ring tipped off its
teeth would leave two joints free); stretched while the chain is still, it is a warning, and
that group does not count as locked for the next move until it relaxes.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

from plc_ctrl.config import TendonGroupConfig

if TYPE_CHECKING:
    from .controller import Controller

OVERLOAD_MARGIN_N = 3.0  # a locked tendon this far above its locked tension is being stretched
OVERLOAD_MARGIN_FRACTION = 0.1


@dataclass
class _Samples:
    low: int = 0  # consecutive samples below the engage threshold
    high: int = 0  # consecutive samples above the maximum
    over: int = 0  # consecutive samples well above the locked tension
    overloaded: bool = False


class TendonWatch:
    def __init__(self, ctl: "Controller"):
        self.ctl = ctl
        self._s = {g.name: _Samples() for g in ctl.cfg.groups}

    def on_sample(self, g: TendonGroupConfig, tension_n: float) -> None:
        s = self._s[g.name]
        s.low = s.low + 1 if tension_n < g.engage_tension_n else 0
        s.high = s.high + 1 if tension_n > g.max_tension_n else 0
        over = tension_n > g.locked_tension_n + max(OVERLOAD_MARGIN_N, OVERLOAD_MARGIN_FRACTION * g.locked_tension_n)
        s.over = s.over + 1 if over else 0

    def overloaded(self, g: TendonGroupConfig) -> bool:
        return self._s[g.name].overloaded

    def check(self, now_s: float) -> bool:
        """Run the checks; False when one latched a fault."""
        ctl = self.ctl
        mover = ctl.active_mover()
        for c in ctl.cfg.chains:
            for g in c.groups:
                s = self._s[g.name]
                t = ctl.tension(g)
                if s.high >= 2:
                    ctl.fault(f"chain {c.name!r} group {g.name!r}: tension {t:.1f} N above "
                              f"max_tension_n {g.max_tension_n:g} N")
                    return False
                locked = all(ctl.joints[(c.name, j)].state == "LOCKED" for j in g.joints)  # type: ignore[attr-defined]
                moving_here = mover is not None and mover.move.chain == c.name
                if locked and moving_here and s.over >= 2:
                    ctl.fault(f"chain {c.name!r} group {g.name!r}: overloaded while joint {mover.move.joint} is "
                              f"free (tension {t:.1f} N > locked {g.locked_tension_n:g} N)")
                    return False
                if locked and s.over >= 2 and not s.overloaded:
                    s.overloaded = True
                    ctl.stats["overloads"] += 1
                    ctl.event("tendon_overload", level="warning", chain=c.name, group=g.name,
                              joints=list(g.joints), tension_n=round(t, 2),
                              locked_tension_n=round(g.locked_tension_n, 2))
                elif s.overloaded and s.over == 0:
                    s.overloaded = False
                    ctl.event("tendon_overload_cleared", chain=c.name, group=g.name, tension_n=round(t, 2))
                if locked and s.low >= 2:
                    ctl.fault(f"chain {c.name!r} group {g.name!r}: lost tension while locked "
                              f"({t:.1f} N < engage {g.engage_tension_n:g} N): tendon snapped? "
                              f"joints {list(g.joints)} may be free")
                    return False
        return True
