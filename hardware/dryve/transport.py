"""Blocking Modbus TCP transport: one socket, timeouts, transparent reconnect, thread-safe.

:class:`TcpTransport` frames requests (it assigns the transaction id), sends them, reads exactly one
answer frame (MBAP length) and checks its transaction id. One lock covers a whole exchange, so
several threads may share an axis.

Failure policy:

* connect: ``connect_timeout_s``; a refused or unreachable peer is a
  :class:`~bonnbot_opt.hardware.dryve.errors.DryveConnectionError`.
* answer: ``timeout_s`` for the whole answer; on expiry the socket is closed (a late answer must not
  be taken for the next request's) and :class:`~bonnbot_opt.hardware.dryve.errors.DryveTimeoutError`
  is raised. The next request reconnects.
* a connection found closed (before sending, by a non-blocking peek) or lost during the exchange is
  reopened and the request sent again, up to ``retries`` times. That is safe for this protocol
  because every gateway request is idempotent: a read has no effect and a write stores a value, so
  writing the same value twice has the effect of writing it once (the controlword acts on *edges*,
  and a repeated value is no edge).
* a mismatched transaction id closes the socket (the stream cannot be trusted) and raises
  :class:`~bonnbot_opt.hardware.dryve.errors.ProtocolError`.
"""

from __future__ import annotations

import logging
import select
import socket
import threading
import time
from collections.abc import Callable

from . import protocol
from .errors import DryveConnectionError, DryveError, DryveTimeoutError, ProtocolError

log = logging.getLogger(__name__)


class TcpTransport:
    """A Modbus TCP client connection to one gateway (``host``, ``port``).

    The connection opens lazily on the first request (or explicitly with :meth:`connect`).
    """

    def __init__(
        self,
        host: str,
        port: int,
        *,
        timeout_s: float = 0.5,
        connect_timeout_s: float = 1.0,
        retries: int = 1,
    ) -> None:
        if timeout_s <= 0 or connect_timeout_s <= 0:
            raise ValueError("timeouts must be > 0")
        self.host = host
        self.port = int(port)
        self.timeout_s = float(timeout_s)
        self.connect_timeout_s = float(connect_timeout_s)
        self.retries = int(retries)
        self._sock: socket.socket | None = None
        self._lock = threading.RLock()
        self._tid = 0
        #: Counters (for diagnostics and tests).
        self.stats = {"requests": 0, "connects": 0, "reconnects": 0, "timeouts": 0}

    # -- connection -------------------------------------------------------------------------------

    @property
    def connected(self) -> bool:
        return self._sock is not None

    def connect(self) -> None:
        """Open the connection if it is not open (``DryveConnectionError`` on failure)."""
        with self._lock:
            if self._sock is None:
                self._open()

    def _open(self) -> None:
        try:
            sock = socket.create_connection((self.host, self.port), timeout=self.connect_timeout_s)
        except TimeoutError:
            raise DryveConnectionError(
                f"connect to {self.host}:{self.port} timed out after {self.connect_timeout_s:g} s"
            ) from None
        except OSError as exc:
            raise DryveConnectionError(
                f"cannot connect to {self.host}:{self.port}: {exc.strerror or exc}"
            ) from None
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._sock = sock
        self.stats["connects"] += 1
        log.debug("connected to %s:%d", self.host, self.port)

    def close(self) -> None:
        """Close the connection (a later request reopens it)."""
        with self._lock:
            self._drop()

    def _drop(self) -> None:
        if self._sock is not None:
            try:
                self._sock.close()
            except OSError:  # pragma: no cover
                pass
            self._sock = None

    def _peer_closed(self) -> bool:
        """True when the peer has closed (or reset) the idle connection."""
        sock = self._sock
        if sock is None:
            return True
        try:
            readable, _, _ = select.select([sock], [], [], 0)
            if not readable:
                return False
            data = sock.recv(1, socket.MSG_PEEK | socket.MSG_DONTWAIT)
        except BlockingIOError:
            return False
        except OSError:
            return True
        if data:
            # Unsolicited bytes on an idle connection: a late answer to a request we gave up on.
            log.warning("%s:%d: discarding unsolicited data on idle connection", self.host, self.port)
            return True
        return True

    # -- exchange ---------------------------------------------------------------------------------

    def next_transaction_id(self) -> int:
        with self._lock:
            self._tid = (self._tid + 1) & 0xFFFF
            return self._tid

    def exchange(self, build: Callable[[int], bytes]) -> bytes:
        """Send the frame ``build(transaction_id)`` and return the answer frame with that id.

        Raises ``DryveConnectionError``, ``DryveTimeoutError`` or ``ProtocolError``.
        """
        with self._lock:
            attempts = self.retries + 1
            for attempt in range(attempts):
                if self._sock is not None and self._peer_closed():
                    log.info("%s:%d: connection closed by peer; reconnecting", self.host, self.port)
                    self._drop()
                    self.stats["reconnects"] += 1
                if self._sock is None:
                    self._open()
                tid = self.next_transaction_id()
                frame = build(tid)
                self.stats["requests"] += 1
                try:
                    answer = self._send_and_receive(frame)
                except DryveError:
                    raise
                except (OSError, _PeerClosed) as exc:  # reset, broken pipe, EOF, unreachable
                    self._drop()
                    if attempt + 1 < attempts:
                        log.info("%s:%d: connection lost (%s); retrying", self.host, self.port, exc)
                        self.stats["reconnects"] += 1
                        continue
                    raise DryveConnectionError(f"connection to {self.host}:{self.port} lost: {exc}") from None
                got_tid = int.from_bytes(answer[0:2], "big")
                if got_tid != tid:
                    self._drop()
                    raise ProtocolError(f"answer has transaction id {got_tid}, expected {tid}")
                return answer
            raise AssertionError("unreachable")  # pragma: no cover

    def _send_and_receive(self, frame: bytes) -> bytes:
        sock = self._sock
        assert sock is not None
        deadline = time.monotonic() + self.timeout_s
        try:
            sock.settimeout(self.timeout_s)
            sock.sendall(frame)
            head = self._recv_exactly(sock, protocol.MBAP_LEN, deadline)
            try:
                total = protocol.frame_length(head)
            except ValueError as exc:
                self._drop()
                raise ProtocolError(f"malformed answer header {head.hex()}: {exc}") from None
            body = self._recv_exactly(sock, total - protocol.MBAP_LEN, deadline)
        except TimeoutError:
            self._drop()
            self.stats["timeouts"] += 1
            raise DryveTimeoutError(
                f"no answer from {self.host}:{self.port} within {self.timeout_s:g} s"
            ) from None
        return head + body

    @staticmethod
    def _recv_exactly(sock: socket.socket, n: int, deadline: float) -> bytes:
        buf = bytearray()
        while len(buf) < n:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise TimeoutError
            sock.settimeout(remaining)
            chunk = sock.recv(n - len(buf))
            if not chunk:
                raise _PeerClosed("peer closed the connection")
            buf += chunk
        return bytes(buf)

    def __enter__(self) -> TcpTransport:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class _PeerClosed(Exception):
    """EOF while waiting for an answer."""
