"""systemd's notify protocol, without a dependency: one datagram to ``$NOTIFY_SOCKET``.

``READY=1`` once the handshake is done, ``WATCHDOG=1`` from the control loop, ``STOPPING=1``
at a stop. Outside systemd (no ``NOTIFY_SOCKET``) every call is a no-op that returns False.
"""

from __future__ import annotations

import os
import socket


def notify(message: str) -> bool:
    """Send ``message`` (e.g. ``"READY=1"``) to the service manager; False if there is none."""
    address = os.environ.get("NOTIFY_SOCKET")
    if not address or address[0] not in "@/":
        return False
    if address[0] == "@":
        address = "\0" + address[1:]  # an abstract socket
    try:
        with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC) as s:
            s.sendto(message.encode(), address)
        return True
    except OSError:
        return False


def watchdog_period_s() -> float | None:
    """Half the watchdog interval systemd set for this process (``WatchdogSec=``), or None."""
    usec, pid = os.environ.get("WATCHDOG_USEC"), os.environ.get("WATCHDOG_PID")
    if not usec or (pid and pid != str(os.getpid())):
        return None
    try:
        return int(usec) / 2e6 if int(usec) > 0 else None
    except ValueError:
        return None
