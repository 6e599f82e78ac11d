"""The reserved way in: a datagram socket the control process reads itself, for ``estop``,
``stop`` and ``status``.

The API (a stream socket in the service process) can be taken: clients hold connections, and a
service process can hang or die. This socket has no connections to hold: a request is one
datagram, ``{"id": …, "op": …}``, and the reply one datagram back to the sender's address (a
client binds an autobound address, ``bind("")``). The control process reads at most
``BUDGET`` datagrams a tick, so no flood of them makes a tick late, and the kernel queues at
most a few per sender's turn, so a flood cannot keep an e-stop out for more than a tick or two.
It is mode 0600 beside the API socket (``plcd-control.sock`` beside ``plcd.sock``), and a
sender whose uid is not plcd's (SCM_CREDENTIALS) is refused. A socket file that vanished is
re-created, and said.
"""

from __future__ import annotations

import json
import os
import socket
import struct
from pathlib import Path
from typing import Any, Callable

BUDGET = 16  # datagrams read a tick
MAX_REQUEST_BYTES = 4096
OPS = ("estop", "stop", "status")
_CREDS = struct.Struct("3i")


def control_socket_path(api_socket: Path) -> Path:
    """``plcd-control.sock`` beside ``plcd.sock`` (``robot-control.sock`` beside ``robot.sock``)."""
    return api_socket.with_name(f"{api_socket.stem}-control{api_socket.suffix}")


class ControlSocket:
    def __init__(self, path: Path, handle: Callable[[str], str], log: Callable[..., None],
                 allowed_uid: int | None = None):
        """``handle(op)`` → the reply's JSON text without its id (``{"ok": …}``)."""
        self.path = Path(path)
        self.handle = handle
        self.log = log
        self.allowed_uid = os.getuid() if allowed_uid is None else allowed_uid
        self.served = 0
        self.refused = 0
        self.recreated = 0
        self._bind()

    def _bind(self) -> None:
        try:
            os.unlink(self.path)  # ours: plcd holds the directory's lock
        except FileNotFoundError:
            pass
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
        old = os.umask(0o177)
        try:
            self.sock.bind(str(self.path))
        finally:
            os.umask(old)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_PASSCRED, 1)
        self.sock.setblocking(False)
        self._inode = os.stat(self.path).st_ino

    def check_path(self) -> None:
        """Re-create the socket file if it was removed (once a second is enough)."""
        try:
            if os.stat(self.path).st_ino == self._inode:
                return
            self.log("control_socket_lost", level="error", path=str(self.path),
                     why="another file is at its path: not touched; plc estop goes through the API")
            self._inode = -1
            return
        except FileNotFoundError:
            pass
        if self._inode == -1:
            return
        self.sock.close()
        self._bind()
        self.recreated += 1
        self.log("control_socket_recreated", level="warning", path=str(self.path))

    def serve(self) -> int:
        """Answer what is waiting, at most BUDGET datagrams; how many were read."""
        n = 0
        for n in range(1, BUDGET + 1):
            try:
                data, ancillary, _, address = self.sock.recvmsg(MAX_REQUEST_BYTES, socket.CMSG_SPACE(_CREDS.size))
            except (BlockingIOError, InterruptedError):
                return n - 1
            except OSError:
                return n - 1
            self._answer(data, ancillary, address)
        return n

    def _answer(self, data: bytes, ancillary: list, address: Any) -> None:
        uid = next((_CREDS.unpack(d[:_CREDS.size])[1] for level, kind, d in ancillary
                    if level == socket.SOL_SOCKET and kind == socket.SCM_CREDENTIALS), None)
        rid: Any = None
        if uid != self.allowed_uid:
            self.refused += 1
            text = json.dumps({"ok": False, "code": "refused",
                               "error": f"peer uid {uid} is not plcd's ({self.allowed_uid}): refused"})
        else:
            try:
                req = json.loads(data.decode("utf-8"))
                rid = req.get("id") if isinstance(req, dict) else None
                op = req.get("op") if isinstance(req, dict) else None
                if not isinstance(rid, (str, int, float, type(None))) or isinstance(rid, bool):
                    rid = None
                if op not in OPS:
                    raise ValueError(f"op: must be one of {', '.join(OPS)} on the control socket, got {op!r}")
                text = self.handle(op)
                self.served += 1
            except (ValueError, UnicodeDecodeError, AttributeError) as e:
                text = json.dumps({"ok": False, "code": "bad_request", "error": f"request: {e}"[:300]})
        if not address:
            return  # an unbound sender cannot be answered
        reply = '{"id":' + json.dumps(rid) + "," + text[1:]
        try:
            self.sock.sendto(reply.encode(), address)
        except OSError:
            pass  # the sender is gone, or its queue is full: it asks again

    def close(self) -> None:
        self.sock.close()
        try:
            if os.stat(self.path).st_ino == self._inode:
                os.unlink(self.path)
        except OSError:
            pass
