"""plc_unix: a python-can bus between processes of one machine, over Unix SOCK_SEQPACKET sockets.

Each bus listens at ``<channel>/<pid>-<n>.sock`` and connects to every other socket there, so
each pair of buses shares one connection and a frame is one packet per peer. Nothing goes
through a network interface. A peer that does not read loses frames (``overflows``) instead of
slowing the sender: on a real bus a slow node overflows its own RX queue, it never holds the wire.
"""

from __future__ import annotations

import collections
import contextlib
import fcntl
import itertools
import os
import select
import socket
import stat
import struct
import threading
from time import time

import can

_HEADER = struct.Struct("<dIBB")  # sender's time.time(), arbitration id, flags, data bytes
_HEADER_BYTES = _HEADER.size
_pack, _unpack = _HEADER.pack, _HEADER.unpack_from
_MAX_DATA_BYTES = 64
_RECV_BYTES = _HEADER_BYTES + _MAX_DATA_BYTES + 1  # one over: a longer packet shows as malformed
_EXTENDED, _REMOTE, _ERROR, _FD, _BRS, _ESI = 1, 2, 4, 8, 16, 32
_BUFFER_BYTES = 4 << 20  # a packet costs ~770 bytes: the default 212 KB holds only ~278 frames
_SUN_PATH_MAX_BYTES = 107
_LONGEST_NAME = "/4194304-999999.sock"  # the highest pid Linux allows, a six-digit counter
_OWN_QUEUE_LEN = 4096
_NOSIGNAL = socket.MSG_NOSIGNAL  # a gone peer is EPIPE, never SIGPIPE, whatever the process set
_bus_numbers = itertools.count()


class UnixBus(can.BusABC):
    """A software CAN bus: every frame sent reaches every other bus on the same channel directory."""

    def __init__(self, channel, can_filters=None, receive_own_messages: bool = False,
                 fd: bool = False, **kwargs):
        if not channel:
            raise can.CanInitializationError("plc_unix needs channel=<directory>")
        self.channel = os.path.abspath(os.fspath(channel))
        self.channel_info = f"plc_unix {self.channel}"
        self._can_protocol = can.CanProtocol.CAN_FD if fd else can.CanProtocol.CAN_20
        self.overflows = self.unacknowledged = self.malformed = 0
        self._peers: dict[int, socket.socket] = {}  # fd → connection
        self._peers_lock = threading.Lock()  # a send thread and a recv thread may both change them
        self._socks: tuple[socket.socket, ...] = ()  # the same, as send() walks them
        self._ready: collections.deque[socket.socket] = collections.deque()  # this round's turns
        self._own = collections.deque() if receive_own_messages else None
        self._own_event = os.eventfd(0, os.EFD_NONBLOCK | os.EFD_CLOEXEC) if receive_own_messages else None
        self._pid = os.getpid()  # a forked child must not unlink its parent's socket
        self._path = self._listener = None
        self._epoll = select.epoll()  # everything: fileno() and recv wait on it
        self._accept_epoll = select.epoll()  # the listener alone: send() checks it for ~0.4 µs
        try:
            if (problem := _channel_problem(self.channel)) is not None:
                raise can.CanInitializationError(f"plc_unix channel {self.channel}: {problem}")
            with _channel_lock(self.channel):
                for entry in os.scandir(self.channel):  # first, so stale files are gone before bind
                    if entry.name.endswith(".sock"):
                        self._connect(entry.path)
                self._listen()
            if self._own_event is not None:
                self._epoll.register(self._own_event, select.EPOLLIN)
            super().__init__(channel=self.channel, can_filters=can_filters, **kwargs)
        except BaseException as e:
            self._close_all()
            if isinstance(e, OSError):
                raise can.CanInitializationError(f"plc_unix channel {self.channel}: {e}") from e
            raise

    @property
    def peers(self) -> int:
        return len(self._socks)

    def fileno(self) -> int:
        """Readable when a frame, a joining peer or an own message waits."""
        return self._epoll.fileno()

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Never blocks: a peer whose buffer is full loses this frame, counted in ``overflows``."""
        if self._accept_epoll.poll(0):
            self._accept()
        pkt = _encode(msg)
        if self._own is not None:
            self._push_own(pkt)
        socks = self._socks
        if not socks:
            self.unacknowledged += 1
            return
        for sock in socks:
            try:
                sock.send(pkt, _NOSIGNAL)
            except BlockingIOError:
                self.overflows += 1
            except OSError:  # EPIPE/ECONNRESET: gone; EBADF: dropped by another thread meanwhile
                self._drop(sock)

    def _recv_internal(self, timeout: float | None):
        """One packet per ready peer per round, so a flooding peer cannot starve a quiet one."""
        if self._own:
            return self._pop_own(), False
        ready = self._ready
        if not ready:
            listener_fd = self._listener.fileno()
            for fd, _ in self._epoll.poll(-1 if timeout is None else timeout):
                if fd == listener_fd:
                    ready.extend(self._accept())  # a new peer may hold frames already
                elif (sock := self._peers.get(fd)) is not None:
                    ready.append(sock)
        while ready:
            msg = self._read(ready.popleft())
            if msg is not None:
                return msg, False
        return None, False

    def _read(self, sock: socket.socket) -> can.Message | None:
        try:
            pkt = sock.recv(_RECV_BYTES)
        except BlockingIOError:
            return None
        except OSError:
            pkt = b""
        if not pkt:  # SEQPACKET reads 0 bytes once the peer has closed
            self._drop(sock)
            return None
        return self._decode(pkt)

    def _decode(self, pkt: bytes) -> can.Message | None:
        size = len(pkt)
        if size >= _HEADER_BYTES:
            timestamp, can_id, flags, n = _unpack(pkt)
            remote = flags & _REMOTE  # a remote frame carries its dlc and no data
            if n <= _MAX_DATA_BYTES and size == _HEADER_BYTES + (0 if remote else n):
                return can.Message(
                    timestamp=timestamp, arbitration_id=can_id, is_extended_id=bool(flags & _EXTENDED),
                    is_remote_frame=bool(remote), is_error_frame=bool(flags & _ERROR),
                    is_fd=bool(flags & _FD), bitrate_switch=bool(flags & _BRS),
                    error_state_indicator=bool(flags & _ESI), dlc=n, data=pkt[_HEADER_BYTES:],
                    channel=self.channel, is_rx=True)
        self.malformed += 1
        return None

    def _push_own(self, pkt: bytes) -> None:
        if len(self._own) >= _OWN_QUEUE_LEN:  # nobody reads them: an RX queue overflowing
            self.overflows += 1
            return
        msg = self._decode(pkt)
        msg.is_rx = False
        self._own.append(msg)
        os.eventfd_write(self._own_event, 1)  # keeps fileno() readable while own messages wait

    def _pop_own(self) -> can.Message:
        msg = self._own.popleft()
        if not self._own:
            with contextlib.suppress(BlockingIOError):
                os.eventfd_read(self._own_event)
            if self._own:  # another thread pushed between the two: readable again
                os.eventfd_write(self._own_event, 1)
        return msg

    def _listen(self) -> None:
        self._listener = sock = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        sock.setblocking(False)
        # a dead process with our pid may have left this name: _connect removed it as stale
        path = os.path.join(self.channel, f"{self._pid}-{next(_bus_numbers)}.sock")
        old_umask = os.umask(0o177)
        try:
            sock.bind(path)
        finally:
            os.umask(old_umask)
        self._path = path
        sock.listen(socket.SOMAXCONN)
        self._epoll.register(sock.fileno(), select.EPOLLIN)
        self._accept_epoll.register(sock.fileno(), select.EPOLLIN)

    def _connect(self, path: str) -> None:
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        sock.setblocking(False)
        try:
            sock.connect(path)
        except BaseException as e:
            sock.close()
            if isinstance(e, ConnectionRefusedError):  # nobody listens: a dead bus's leftover
                with contextlib.suppress(FileNotFoundError):
                    os.unlink(path)
            elif not isinstance(e, (FileNotFoundError, BlockingIOError)):  # gone / backlog full
                raise
            return
        self._add_peer(sock)

    def _accept(self) -> list[socket.socket]:
        accepted = []
        while True:
            try:
                sock, _ = self._listener.accept()
            except (BlockingIOError, ConnectionAbortedError):
                return accepted
            sock.setblocking(False)
            self._add_peer(sock)
            accepted.append(sock)

    def _add_peer(self, sock: socket.socket) -> None:
        for option in (socket.SO_SNDBUF, socket.SO_RCVBUF):
            with contextlib.suppress(OSError):  # the kernel grants up to net.core.[wr]mem_max
                sock.setsockopt(socket.SOL_SOCKET, option, _BUFFER_BYTES)
        fd = sock.fileno()
        with self._peers_lock:
            self._peers[fd] = sock
            self._socks = tuple(self._peers.values())
        self._epoll.register(fd, select.EPOLLIN)

    def _drop(self, sock: socket.socket) -> None:
        fd = sock.fileno()  # -1 once closed, so a second drop finds nothing
        with self._peers_lock:
            if self._peers.pop(fd, None) is None:
                return
            self._socks = tuple(self._peers.values())
        with contextlib.suppress(ValueError):
            self._ready.remove(sock)
        with contextlib.suppress(OSError, ValueError):
            self._epoll.unregister(fd)
        sock.close()

    def shutdown(self) -> None:
        if self._is_shutdown:
            return
        self._close_all()
        super().shutdown()

    def _close_all(self) -> None:
        for sock in self._socks:
            self._drop(sock)
        if self._listener is not None:
            self._listener.close()
        if self._path is not None and os.getpid() == self._pid:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(self._path)
        self._path = None
        self._epoll.close()
        self._accept_epoll.close()
        if self._own_event is not None:
            os.close(self._own_event)
            self._own_event = None

    @staticmethod
    def _detect_available_configs():
        return []


def _encode(msg: can.Message) -> bytes:
    flags = (msg.is_extended_id | msg.is_remote_frame << 1 | msg.is_error_frame << 2
             | msg.is_fd << 3 | msg.bitrate_switch << 4 | msg.error_state_indicator << 5)
    n = msg.dlc if msg.is_remote_frame else len(msg.data)
    if n > _MAX_DATA_BYTES:
        raise ValueError(f"plc_unix: a CAN frame carries at most {_MAX_DATA_BYTES} bytes, not {n}")
    header = _pack(time(), msg.arbitration_id, flags, n)
    return header if msg.is_remote_frame else header + msg.data


def _channel_problem(path: str) -> str | None:
    """Creates the directory; what makes it unfit, if anything. Only this uid may reach the
    sockets: whoever can connect can inject frames."""
    longest = len(os.fsencode(path + _LONGEST_NAME))
    if longest > _SUN_PATH_MAX_BYTES:
        return (f"its socket paths could take {longest} bytes, over the {_SUN_PATH_MAX_BYTES}"
                " a Unix socket allows: use a shorter path")
    try:
        os.makedirs(path, mode=0o700)
    except FileExistsError:
        pass
    except OSError as e:
        return f"cannot create it: {e.strerror}"
    st = os.stat(path)
    mode = stat.S_IMODE(st.st_mode)
    if not stat.S_ISDIR(st.st_mode):
        return "it exists and is not a directory"
    if st.st_uid != os.geteuid():
        return f"it belongs to uid {st.st_uid}, not to this process's uid {os.geteuid()}"
    if mode & 0o077:
        return f"{'others' if mode & 0o007 else 'its group'} can enter it (mode {mode:04o}): chmod 700 {path}"
    return None


@contextlib.contextmanager
def _channel_lock(path: str):
    """Joins one at a time: two buses opening at once would otherwise connect to each other
    twice (every frame delivered twice), or one could see the other bound but not yet listening
    and unlink it as stale."""
    fd = os.open(os.path.join(path, ".lock"), os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o600)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)
