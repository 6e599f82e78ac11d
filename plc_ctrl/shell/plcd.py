"""The ``plcd`` command: signals handled first, the daemon imported after (its imports take a
good fraction of a second, and a SIGINT or SIGUSR1 in that window must not kill it); handled to
the end (a late Ctrl-C must not turn a clean stop's exit status into death by signal)."""

from __future__ import annotations

import sys

from plc_ctrl.shell.signals import Signals


def main(argv: list[str] | None = None) -> int:
    signals = Signals()
    signals.install()  # kept to the end: a signal while the process exits must not change its exit status
    from plc_ctrl.shell import daemon

    return daemon.run(argv, signals)


if __name__ == "__main__":
    sys.exit(main())
