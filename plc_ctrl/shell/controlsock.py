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

import errno
import json
import math
import os
import socket
import struct
from pathlib import Path
from typing import Any, Callable

BUDGET = 16  # datagrams read a tick
MAX_REQUEST_BYTES = 4096
OPS = ("estop", "stop", "status")
_CREDS = struct.Struct("3i")


def _refusal(code: str, error: str) -> str:
    return json.dumps({"ok": False, "code": code, "error": error[:300]})


def _no_constant(name: str) -> Any:
    raise ValueError(f"{name} is not JSON")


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
        self._lost: str | None = None
        self._bind()

    def _bind(self) -> None:
        """A fresh socket at the path, non-blocking from its first moment; ``self.sock`` is only
        ever a bound, non-blocking socket (a failed bind leaves the old one, closed or not)."""
        try:
            os.unlink(self.path)  # ours: plcd holds the directory's lock
        except FileNotFoundError:
            pass
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC | socket.SOCK_NONBLOCK)
        try:
            old = os.umask(0o177)
            try:
                sock.bind(str(self.path))
            finally:
                os.umask(old)
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_PASSCRED, 1)
            try:
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 1 << 20)  # a status fits a datagram
            except OSError:
                pass
            self._inode = os.stat(self.path).st_ino
        except OSError:
            sock.close()
            raise
        self.sock = sock

    def check_path(self) -> None:
        """Re-create the socket file if it was removed (once a second is enough). One that cannot
        be re-created (its directory gone) or that another file took is said once, never raised:
        plc estop then goes through the API."""
        try:
            inode = os.lstat(self.path).st_ino
        except FileNotFoundError:
            inode = None
        except OSError:
            return
        if inode == self._inode:
            self._lost = None
            return
        if inode is not None:  # another file there: not ours to remove
            self._say_lost("another file is at its path (not touched)")
            return
        old = self.sock
        try:
            self._bind()
        except OSError as e:
            self._say_lost(f"cannot make it again ({e.strerror or e})")
            return
        old.close()
        self._lost = None
        self.recreated += 1
        self.log("control_socket_recreated", level="warning", path=str(self.path))

    def _say_lost(self, why: str) -> None:
        if self._lost != why:
            self._lost = why
            self.log("control_socket_lost", level="error", path=str(self.path),
                     why=f"{why}: plc estop goes through the API until it is back")

    def serve(self) -> int:
        """Answer what is waiting, at most BUDGET datagrams; how many were read."""
        n = 0
        for n in range(1, BUDGET + 1):
            try:
                data, ancillary, flags, address = self.sock.recvmsg(MAX_REQUEST_BYTES,
                                                                    socket.CMSG_SPACE(_CREDS.size))
            except OSError:  # nothing waiting (BlockingIOError), or the socket is gone
                return n - 1
            try:
                text, rid = self._answer(data, ancillary, bool(flags & socket.MSG_TRUNC))
            except Exception as e:  # nothing a sender writes may reach past here
                text, rid = _refusal("internal", f"internal error: {type(e).__name__}: {e}"), None
            self._reply(text, rid, address)
        return n

    def _answer(self, data: bytes, ancillary: list, truncated: bool) -> tuple[str, Any]:
        """(the reply's JSON text without its id, the id to echo)."""
        uid = next((_CREDS.unpack(d[:_CREDS.size])[1] for level, kind, d in ancillary
                    if level == socket.SOL_SOCKET and kind == socket.SCM_CREDENTIALS), None)
        if uid != self.allowed_uid:
            self.refused += 1
            return _refusal("refused", f"peer uid {uid} is not plcd's ({self.allowed_uid}): refused"), None
        if truncated:
            return _refusal("bad_request", f"request: longer than {MAX_REQUEST_BYTES} bytes: refused"), None
        try:
            req = json.loads(data.decode("utf-8"), parse_constant=_no_constant)
        except (ValueError, UnicodeDecodeError, RecursionError) as e:
            return _refusal("bad_request", f"request: not JSON: {type(e).__name__}: {e}"), None
        if not isinstance(req, dict):
            return _refusal("bad_request", 'request: must be a JSON object {"id": …, "op": …}'), None
        rid = req.get("id")
        if not (rid is None or isinstance(rid, str) or (isinstance(rid, (int, float)) and not isinstance(rid, bool)
                                                        and math.isfinite(rid))):
            rid = None
        op = req.get("op")
        if op not in OPS:
            return _refusal("bad_request", f"request: op: must be one of {', '.join(OPS)} on the control socket, "
                                           f"got {str(op)[:40]!r}"), rid
        self.served += 1
        return self.handle(op), rid

    def _reply(self, text: str, rid: Any, address: Any) -> None:
        if not address:
            return  # an unbound sender cannot be answered
        reply = ('{"id":' + json.dumps(rid) + "," + text[1:]).encode()
        try:
            self.sock.sendto(reply, address)
        except OSError as e:
            if e.errno == errno.EMSGSIZE:  # larger than a datagram may be: say so, in one
                try:
                    self.sock.sendto(('{"id":' + json.dumps(rid) + "," + _refusal(
                        "refused", f"the reply ({len(reply)} bytes) is larger than a datagram: ask the API")[1:]).encode(),
                        address)
                except OSError:
                    pass
            # else: the sender is gone, or its queue is full: it asks again

    def close(self) -> None:
        self.sock.close()
        try:
            if os.stat(self.path).st_ino == self._inode:
                os.unlink(self.path)
        except OSError:
            pass
