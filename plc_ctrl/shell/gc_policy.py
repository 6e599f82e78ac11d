"""The control process's garbage collector: never in a tick, only in a tick's slack, bounded.

Measured on the old single-process daemon: gen-2 collections of 27 and 97.6 ms on the loop
thread, one exactly at a node WATCHDOG fault. So after start-up everything alive is frozen
(``gc.freeze``: never scanned again) and automatic collection is off; ``in_slack(spare_s)``,
called after a tick, collects the youngest generation that is due when the time left before
the next wake-up covers that generation's last measured pause (× 2, at least ``MIN_SPARE_S``).
When garbage piles up (``PILE_UP`` thresholds) without such a tick, the cheapest collection
(generation 0) runs anyway and is counted as forced. A generation-2 collection whose survivors
would make the next one too long for any tick is followed by a freeze of those survivors:
the control process's long-lived objects (its windows of records) are not rescanned forever.
"""

from __future__ import annotations

import gc
import time
from typing import Any

MIN_SPARE_S = 0.0005
PILE_UP = 10
REFREEZE_PAUSE_S = 0.001  # a gen-2 pause longer than this: freeze its survivors


class GcPolicy:
    def __init__(self) -> None:
        self.active = False
        self.used = False  # started once (the report of an ended loop says so)
        self.collections = [0, 0, 0]
        self.forced = 0
        self.refreezes = 0
        self.pause_s = [0.0, 0.0, 0.0]  # each generation's last pause
        self.longest_pause_s = 0.0
        self._was_enabled = True

    def start(self) -> None:
        """After start-up: collect once, freeze what survived, no automatic collection."""
        self._was_enabled = gc.isenabled()
        gc.disable()
        t = time.perf_counter()
        gc.collect()
        self.startup_collect_s = time.perf_counter() - t
        gc.freeze()
        self.active = self.used = True

    def stop(self) -> None:
        if not self.active:
            return
        gc.unfreeze()
        if self._was_enabled:
            gc.enable()
        self.active = False

    def in_slack(self, spare_s: float) -> None:
        if not self.active:
            return
        counts, thresholds = gc.get_count(), gc.get_threshold()
        if counts[0] < thresholds[0]:
            return
        generation = 2 if counts[2] >= thresholds[2] and counts[1] >= thresholds[1] else 1 if counts[1] >= thresholds[1] else 0
        while generation > 0 and spare_s < self._needs_s(generation):
            generation -= 1
        if spare_s < self._needs_s(generation):
            if counts[0] < PILE_UP * thresholds[0]:
                return  # wait for a tick with time to spare
            self.forced += 1
        self._collect(generation)

    def _needs_s(self, generation: int) -> float:
        return max(MIN_SPARE_S, 2.0 * self.pause_s[generation])

    def _collect(self, generation: int) -> None:
        t = time.perf_counter()
        gc.collect(generation)
        pause = time.perf_counter() - t
        if generation == 2 and pause > REFREEZE_PAUSE_S:
            gc.freeze()
            self.refreezes += 1
            pause_next = 0.0  # what is left to scan is young again
        else:
            pause_next = pause
        self.pause_s[generation] = pause_next
        self.collections[generation] += 1
        self.longest_pause_s = max(self.longest_pause_s, pause)

    def report(self) -> dict[str, Any]:
        return {"frozen": self.used, "collections": list(self.collections), "forced": self.forced,
                "refreezes": self.refreezes, "longest_pause_ms": round(self.longest_pause_s * 1e3, 3)}
