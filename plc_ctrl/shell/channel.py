"""The bounded channel between plcd's two processes: one pickled dict a packet over a Unix
SOCK_SEQPACKET socketpair, non-blocking at both ends.

The control process never blocks on it. A packet the socket does not take waits in an outbox of
at most ``max_packets``; when that is full the oldest goes and what it carried is counted
(``dropped``: packets, events, record items), so the service process can say what it lost. While
packets wait, only the newest status snapshot and telemetry sample matter: older ones are taken
out of the waiting packets. Reading takes at most ``budget`` packets a call, so a flood of
commands costs a tick a bounded time.

Both ends are plcd's own processes (a parent and the child it started with this socketpair), so
pickle is safe here; nothing a client sends is unpickled.
"""

from __future__ import annotations

import errno
import pickle
import socket
from collections import deque
from typing import Any

BUFFER_BYTES = 4 << 20  # a packet costs ~770 bytes of socket buffer beyond its data
MAX_PACKETS = 4096
FLUSH_BUDGET = 32  # packets sent a call
LATEST_ONLY = ("snapshot", "sample")
REOPEN_MARK = "_reopen_log"  # on an event: the service process reopens the event log before writing it


def channel_pair() -> tuple[socket.socket, socket.socket]:
    a, b = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    for s in (a, b):
        for opt in (socket.SO_SNDBUF, socket.SO_RCVBUF):
            try:
                s.setsockopt(socket.SOL_SOCKET, opt, BUFFER_BYTES)
            except OSError:
                pass
        s.setblocking(False)
    return a, b


class Channel:
    def __init__(self, sock: socket.socket, max_packets: int = MAX_PACKETS):
        self.sock = sock
        self.sock.setblocking(False)
        self.max_packets = max_packets
        self.outbox: deque[dict[str, Any]] = deque()
        self._holder: dict[str, dict[str, Any]] = {}  # the newest packet holding each LATEST_ONLY key
        self._head: tuple[dict[str, Any], bytes] | None = None  # the first waiting packet, pickled
        self.closed = False
        self.sent = 0
        self.dropped = {"packets": 0, "events": 0, "record": 0, "too_large": 0}
        self._buffer = bytearray(2 * BUFFER_BYTES)  # no packet is larger than the sender's buffer
        self._view = memoryview(self._buffer)

    # -- sending -------------------------------------------------------------------------------
    def put(self, packet: dict[str, Any]) -> None:
        """Queue a packet and send what the socket takes (at most FLUSH_BUDGET packets)."""
        for key in LATEST_ONLY:  # the newest snapshot and sample supersede a waiting one
            if key in packet:
                older = self._holder.get(key)
                if older is not None:
                    older.pop(key, None)  # (harmless if it was sent meanwhile)
                self._holder[key] = packet
        self.outbox.append(packet)
        while len(self.outbox) > self.max_packets:
            self._drop(self.outbox.popleft())
        self.flush()

    def flush(self, budget: int = FLUSH_BUDGET) -> bool:
        """Send from the outbox until the socket is full or ``budget`` packets went (a peer that
        wakes after a long stall gets its backlog over several ticks, not in one); True if it is
        empty now."""
        while self.outbox and not self.closed and budget > 0:
            budget -= 1
            packet = self.outbox[0]
            if not packet:
                self.outbox.popleft()
                continue
            if self._head is None or self._head[0] is not packet:  # pickled once, however often it waits
                self._head = (packet, pickle.dumps(packet, protocol=pickle.HIGHEST_PROTOCOL))
            data = self._head[1]
            try:
                self.sock.send(data)
            except BlockingIOError:
                return False
            except OSError as e:
                if e.errno == errno.EMSGSIZE:  # larger than the socket's buffer
                    self._drop(self.outbox.popleft())
                    self.dropped["too_large"] += 1
                    continue
                self.closed = True  # the other process is gone
                return False
            self.outbox.popleft()
            self._head = None
            self.sent += 1
        return not self.outbox

    def _drop(self, packet: dict[str, Any]) -> None:
        self.dropped["packets"] += 1
        self.dropped["events"] += len(packet.get("events", ()))
        self.dropped["record"] += len(packet.get("record", ()))

    # -- receiving -----------------------------------------------------------------------------
    def recv(self, budget: int = 64) -> list[dict[str, Any]]:
        """Up to ``budget`` packets waiting now (never blocks); ``closed`` once the peer is gone."""
        out: list[dict[str, Any]] = []
        while len(out) < budget and not self.closed:
            try:
                n = self.sock.recv_into(self._buffer)
            except BlockingIOError:
                break
            except OSError:
                self.closed = True
                break
            if not n:
                self.closed = True
                break
            out.append(pickle.loads(self._view[:n]))
        return out

    def close(self) -> None:
        self.closed = True
        try:
            self.sock.close()
        except OSError:
            pass
