"""``wait: {seconds}`` — hold still for a while (a declared load may come and go meanwhile)."""

from __future__ import annotations

from .base import Executor

_EPS = 1e-9


class WaitExecutor(Executor):
    state = "WAIT"

    def start(self, now_s: float) -> None:
        import numpy as np

        from .stiffness import check_after

        ctl = self.ctl
        for name in sorted(ctl.declared_load):  # the chain must hold what is declared, where it stands
            chain = ctl.cfg.chain(name)
            why = ctl.why_load_unchecked(chain) or check_after(
                ctl.cfg, chain, np.array(ctl.estimate.q_rad[name]), ctl.programmed_tensions_or_slack(),
                ctl.declared_load[name])
            if why:
                self.refuse(why)
                return
        self.start_s = now_s
        ctl.event("goal_started", where=self.where, kind="wait", duration_s=self.goal.duration_s)

    def tick(self, now_s: float) -> None:
        if now_s - self.start_s + _EPS >= self.goal.duration_s:
            self.finish()
