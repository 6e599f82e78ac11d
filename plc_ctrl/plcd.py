"""The ``plcd`` command: signals handled first, the daemon imported after (its imports take a
good fraction of a second, and a SIGINT or SIGUSR1 in that window must not kill it)."""

from __future__ import annotations

import sys

from plc_ctrl.signals import Signals


def main(argv: list[str] | None = None) -> int:
    signals = Signals()
    signals.install()
    try:
        from plc_ctrl import daemon

        return daemon.run(argv, signals)
    finally:
        signals.restore()


if __name__ == "__main__":
    sys.exit(main())
