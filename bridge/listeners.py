"""Non-blocking listeners the real-time loop polls for incoming telemetry.

The bridge's loop runs at 1 kHz on the monotonic clock and must never block, so every
listener here owns a non-blocking socket and offers one call, :meth:`Listener.poll`, that
drains what the kernel (or libzmq) has already queued and returns at once, ``[]`` when
nothing is waiting. The listeners only move bytes: each datagram or message becomes a
:class:`Packet` (payload, monotonic receive time, source); decoding is the decoders' job
(:mod:`bridge.decoders`).

Transports and URLs (see :func:`open_listener`):

``udp://HOST:PORT``
    :class:`UdpListener`, for games that send UDP telemetry. The default host is the
    loopback ``127.0.0.1``; binding any other address (``0.0.0.0``, a LAN address, ``::``)
    needs the explicit keyword ``allow_remote=True``, which is never read from the URL.
``zmq+sub://HOST:PORT``
    :class:`ZmqSubListener`, a ZeroMQ SUB socket, for programs that publish poses (JSON
    or the native binary format). It connects by default; ``?bind=1`` (or ``bind=True``)
    binds instead, e.g. ``zmq+sub://127.0.0.1:5556?bind=1``; the wildcard
    ``zmq+sub://*:PORT?bind=1`` binds all interfaces and, like UDP, needs
    ``allow_remote=True``.
``zmq+pull://HOST:PORT``
    :class:`ZmqPullListener`, a ZeroMQ PULL socket, same options (no topic).

Query options, e.g. ``udp://127.0.0.1:20777?latest_only=1&max_size=2048``:
``latest_only``, ``max_size``, ``max_packets`` and ``rcvbuf`` (UDP), ``allowed_sources``
(comma-separated IPs); for ZeroMQ also ``bind``, ``conflate``, ``topic`` (SUB),
``maxmsgsize`` and ``rcvhwm``.

Filtering and accounting, identical for all listeners (:class:`ListenerStats`):

* every datagram or message read from the socket counts as ``received``;
* it is then either ``accepted`` or dropped and counted for one reason only:
  ``dropped_size`` (longer than ``max_size``), ``dropped_source`` (sender not in the
  allowlist) or ``dropped_multipart`` (ZeroMQ: more than one frame; the contract is one
  frame per message), so ``received == accepted + dropped_size + dropped_source +
  dropped_multipart`` always holds;
* with ``latest_only=True`` a poll returns only the newest accepted packet; the older
  ones read by the same poll are counted as ``superseded`` (a subset of ``accepted``, not
  an error: the loop wants the latest state);
* ``errors`` counts socket errors (other than "nothing queued"); a poll that meets one
  stops draining and returns what it has; it never raises for anything the network sends.

Each poll reads at most ``max_packets`` datagrams or messages (accepted or not), so a
flood cannot stall the loop; the rest stays queued for the next poll.

ZeroMQ caveats (libzmq behaviour, not ours):

* ``ZMQ_MAXMSGSIZE`` (set to ``max_size`` unless ``maxmsgsize`` says otherwise) makes
  libzmq *disconnect* a TCP peer that sends a longer message; the message, and what the
  peer had queued behind it, never reach us and cannot be counted; the peer reconnects
  after ``ZMQ_RECONNECT_IVL`` (100 ms). The size check in :meth:`poll` counts the
  oversize messages that do reach us (``maxmsgsize=-1`` disables the libzmq limit so
  that every oversize message is counted instead of cutting the connection).
* ``ZMQ_CONFLATE`` keeps only the newest message per connection but does not support
  multipart messages: libzmq then delivers the *last frame* alone, as if it were a
  single-frame message, which no listener can detect. Publishers that feed a conflating
  listener must send single-frame messages.
* ``Packet.source`` is the peer's IP address as libzmq reports it (``Peer-Address``);
  libzmq does not expose the peer's port, so there is none.
"""

from __future__ import annotations

import errno
import ipaddress
import select
import socket
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, fields
from typing import Any, Protocol, Self, runtime_checkable
from urllib.parse import parse_qsl, urlsplit

import zmq

from cdpr.fastinit import slot_filler

__all__ = [
    "DEFAULT_MAX_PACKETS",
    "DEFAULT_UDP_MAX_SIZE",
    "DEFAULT_ZMQ_MAX_SIZE",
    "Listener",
    "ListenerStats",
    "Packet",
    "UdpListener",
    "ZmqPullListener",
    "ZmqSubListener",
    "open_listener",
]

DEFAULT_UDP_MAX_SIZE = 4096
"""Default largest accepted UDP payload (bytes). Game telemetry fits an Ethernet frame
(Forza 331 B, F1 at most ~1.5 kB, DiRT 264 B), so 4 KiB leaves room and still drops junk."""

DEFAULT_ZMQ_MAX_SIZE = 65536
"""Default largest accepted ZeroMQ message (bytes); JSON poses are a few hundred bytes."""

DEFAULT_MAX_PACKETS = 256
"""Default bound on the datagrams or messages one poll reads."""

_MIN_RCVBUF = 65536
_RCVBUF_DATAGRAMS = 64
_WSAEMSGSIZE = 10040  # Windows reports a truncated datagram as an error, not a short read
_SOURCE_CACHE_LIMIT = 256
_RECVFROM_MAX_SIZE = 65536
"""Below this max_size (bytes) a poll reads each datagram into a new bytes object
(``recvfrom``); above, into the listener's buffer, then copies it."""
_TRUE = frozenset({"1", "true", "yes", "on"})
_FALSE = frozenset({"0", "false", "no", "off"})


@dataclass(frozen=True, slots=True)
class Packet:
    """One datagram or single-frame message, as received.

    Attributes
    ----------
    data : bytes
        The payload, unchanged.
    t_recv : float
        ``time.monotonic()`` (s) just after the payload was read from the socket.
    source : str
        The sender: ``"host:port"`` for UDP (``"[v6addr]:port"`` for IPv6); the peer IP
        for ZeroMQ (libzmq gives no port), or the endpoint when libzmq gives no address.
    """

    data: bytes
    t_recv: float
    source: str


_new_packet = slot_filler(Packet)
"""``Packet(data, t_recv, source)`` through its slots (~0.4 us a datagram instead of ~1.1)."""


@dataclass(slots=True)
class ListenerStats:
    """Counters of one listener since it was opened (see the module docstring).

    Attributes
    ----------
    received : int
        Datagrams or messages read from the socket.
    accepted : int
        Of those, the ones that passed the size, source and single-frame checks.
    dropped_size : int
        Dropped for being longer than ``max_size``.
    dropped_source : int
        Dropped for coming from a sender outside the allowlist.
    superseded : int
        Accepted but not returned because a newer one came in the same poll
        (``latest_only``); a subset of ``accepted``.
    errors : int
        Socket errors met while polling.
    dropped_multipart : int
        ZeroMQ only: messages of more than one frame, dropped whole.
    """

    received: int = 0
    accepted: int = 0
    dropped_size: int = 0
    dropped_source: int = 0
    superseded: int = 0
    errors: int = 0
    dropped_multipart: int = 0

    @property
    def dropped(self) -> int:
        """All drops: ``dropped_size + dropped_source + dropped_multipart``."""
        return self.dropped_size + self.dropped_source + self.dropped_multipart

    @property
    def delivered(self) -> int:
        """Packets handed to the caller: ``accepted - superseded``."""
        return self.accepted - self.superseded

    def as_dict(self) -> dict[str, int]:
        """The counters as a plain dict (field name to count), e.g. for logging."""
        return {f.name: getattr(self, f.name) for f in fields(self)}


@runtime_checkable
class Listener(Protocol):
    """What the loop needs from a listener, whatever the transport."""

    @property
    def url(self) -> str:
        """The listener's URL with the port actually bound or connected."""
        ...

    @property
    def stats(self) -> ListenerStats:
        """The listener's counters (live; the same object across polls)."""
        ...

    def poll(self, max_packets: int | None = None) -> list[Packet]:
        """Return what is queued now, oldest first, without blocking."""
        ...

    def close(self) -> None:
        """Close the socket; idempotent."""
        ...


# ---------------------------------------------------------------------------------------
# helpers
# ---------------------------------------------------------------------------------------


def _check_max_size(max_size: int) -> int:
    if isinstance(max_size, bool) or not isinstance(max_size, int) or max_size < 0:
        raise ValueError(f"max_size must be an integer >= 0 (bytes), got {max_size!r}")
    return max_size


def _check_max_packets(max_packets: int) -> int:
    if isinstance(max_packets, bool) or not isinstance(max_packets, int) or max_packets < 1:
        raise ValueError(f"max_packets must be an integer >= 1, got {max_packets!r}")
    return max_packets


def _check_port(port: int, *, allow_zero: bool = True) -> int:
    if isinstance(port, bool) or not isinstance(port, int) or not 0 <= port <= 65535:
        raise ValueError(f"port must be an integer in 0..65535, got {port!r}")
    if port == 0 and not allow_zero:
        raise ValueError("port 0 (an ephemeral port) only makes sense when binding")
    return port


def _allowlist(sources: Iterable[str] | None) -> frozenset[str] | None:
    """Normalised IP strings, plus the IPv4-mapped IPv6 form of every IPv4 address."""
    if sources is None:
        return None
    if isinstance(sources, str | bytes):
        raise ValueError("allowed_sources must be a collection of IP addresses, not a string")
    out: set[str] = set()
    for src in sources:
        try:
            ip = ipaddress.ip_address(str(src).strip())
        except ValueError:
            raise ValueError(f"allowed_sources: {src!r} is not an IP address") from None
        out.add(str(ip))
        if isinstance(ip, ipaddress.IPv4Address):
            out.add(f"::ffff:{ip}")
        elif ip.ipv4_mapped is not None:
            out.add(str(ip.ipv4_mapped))
    return frozenset(out)


def _is_loopback(host: str) -> bool:
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def _remote_error(host: str, what: str) -> ValueError:
    return ValueError(
        f"refusing to bind {what} to {host!r}, which is not a loopback address: the "
        "bridge listens on 127.0.0.1 unless asked; pass allow_remote=True to accept "
        "packets from other machines"
    )


class _ListenerBase:
    """Shared state: stats, closed flag, context manager."""

    _url: str
    _stats: ListenerStats
    _max_packets: int
    _latest_only: bool

    @property
    def url(self) -> str:
        """The listener's URL, with the port actually bound (or connected to)."""
        return self._url

    @property
    def stats(self) -> ListenerStats:
        """The live counters (the same object for the listener's whole life)."""
        return self._stats

    @property
    def latest_only(self) -> bool:
        """Whether a poll returns only the newest packet."""
        return self._latest_only

    @property
    def closed(self) -> bool:
        """True once :meth:`close` was called."""
        return self._sock is None

    def close(self) -> None:  # pragma: no cover - overridden
        raise NotImplementedError

    def _limit(self, max_packets: int | None) -> int:
        if self.closed:
            raise RuntimeError(f"{self._url}: poll() on a closed listener")
        return self._max_packets if max_packets is None else _check_max_packets(max_packets)

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        state = "closed" if self.closed else "open"
        return f"<{type(self).__name__} {self._url} {state}>"


# ---------------------------------------------------------------------------------------
# UDP
# ---------------------------------------------------------------------------------------


class UdpListener(_ListenerBase):
    """A non-blocking UDP socket bound to ``host:port`` (loopback unless asked).

    Parameters
    ----------
    host : str
        Address to bind, an IP literal or ``localhost``; default ``127.0.0.1``. A
        non-loopback address needs ``allow_remote=True``.
    port : int
        Port to bind; 0 takes an ephemeral port (read it back from :attr:`port`).
    allow_remote : bool
        Permit binding a non-loopback address (all interfaces, a LAN address).
    allowed_sources : iterable of str, optional
        Sender IPs to accept; datagrams from any other sender are dropped and counted
        (``dropped_source``). ``None`` (the default) accepts every sender.
    max_size : int
        Largest accepted payload (bytes); longer datagrams are dropped and counted
        (``dropped_size``). The socket reads into a buffer of ``max_size + 1`` bytes, so a
        datagram that fills it was truncated by the kernel and is known to be oversize.
    rcvbuf : int, optional
        ``SO_RCVBUF`` to request (bytes); default ``max(64 * max_size, 64 KiB)``, a few
        tens of ms of telemetry: enough for a loop hiccup, not so much that stale state
        piles up. The kernel may double or cap it; :attr:`rcvbuf` has the effective value.
    latest_only : bool
        Make :meth:`poll` drain the queue and return only the newest packet.
    max_packets : int
        Default bound on the datagrams one poll reads.
    clock : callable, optional
        Receive-time clock; ``time.monotonic`` (tests may pass another).

    Raises
    ------
    ValueError
        A non-loopback host without ``allow_remote``, a bad port, size or allowlist.
    OSError
        The address cannot be bound (in use, not local).
    """

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int = 0,
        *,
        allow_remote: bool = False,
        allowed_sources: Iterable[str] | None = None,
        max_size: int = DEFAULT_UDP_MAX_SIZE,
        rcvbuf: int | None = None,
        latest_only: bool = False,
        max_packets: int = DEFAULT_MAX_PACKETS,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self._sock: socket.socket | None = None
        self._max_size = _check_max_size(max_size)
        self._max_packets = _check_max_packets(max_packets)
        self._allowed = _allowlist(allowed_sources)
        self._latest_only = bool(latest_only)
        self._clock = clock
        self._stats = ListenerStats()
        self._sources: dict[tuple[Any, ...], str] = {}
        _check_port(port)

        family, address = self._resolve(host, port)
        if not _is_loopback(address) and not allow_remote:
            raise _remote_error(host, "the UDP listener")
        if rcvbuf is None:
            rcvbuf = max(_RCVBUF_DATAGRAMS * max_size, _MIN_RCVBUF)
        elif isinstance(rcvbuf, bool) or not isinstance(rcvbuf, int) or rcvbuf < 1:
            raise ValueError(f"rcvbuf must be a positive integer (bytes), got {rcvbuf!r}")

        sock = socket.socket(family, socket.SOCK_DGRAM)
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
            sock.bind((address, port))
            sock.setblocking(False)
        except BaseException:
            sock.close()
            raise
        self._sock = sock
        # A zero-timeout readiness check costs ~0.6 us where a recv failing with EAGAIN
        # (a raised BlockingIOError) costs ~2.3 us; Windows has no poll(), it relies on EAGAIN.
        self._ready: Callable[[int], list[tuple[int, int]]] | None = None
        if hasattr(select, "poll"):
            poller = select.poll()
            poller.register(sock.fileno(), select.POLLIN)
            self._ready = poller.poll
        self._queued = False  # wait() returned True: poll() needs no readiness check
        self._fds = (sock.fileno(),)
        self._rcvbuf = sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
        self._buf = bytearray(max_size + 1)
        self._view = memoryview(self._buf)
        bound = sock.getsockname()
        self._host, self._port = bound[0], bound[1]
        shown = f"[{self._host}]" if family == socket.AF_INET6 else self._host
        self._url = f"udp://{shown}:{self._port}"

    @staticmethod
    def _resolve(host: str, port: int) -> tuple[socket.AddressFamily, str]:
        if not host:
            raise ValueError("host is missing: give an address to bind, e.g. 127.0.0.1")
        if host == "localhost":
            return socket.AF_INET, "127.0.0.1"
        try:
            ip = ipaddress.ip_address(host)
        except ValueError:
            try:
                info = socket.getaddrinfo(host, port, type=socket.SOCK_DGRAM)
            except socket.gaierror as exc:
                raise ValueError(f"host {host!r} does not resolve: {exc}") from None
            fam, _, _, _, sockaddr = info[0]
            return socket.AddressFamily(fam), str(sockaddr[0])
        fam = socket.AF_INET6 if ip.version == 6 else socket.AF_INET
        return fam, str(ip)

    @property
    def host(self) -> str:
        """The bound address."""
        return self._host

    @property
    def port(self) -> int:
        """The bound port (the ephemeral one when 0 was asked)."""
        return self._port

    @property
    def address(self) -> tuple[str, int]:
        """``(host, port)`` to send to."""
        return self._host, self._port

    @property
    def max_size(self) -> int:
        """Largest accepted payload (bytes)."""
        return self._max_size

    @property
    def rcvbuf(self) -> int:
        """Effective ``SO_RCVBUF`` as the kernel reports it (bytes)."""
        return self._rcvbuf

    def fileno(self) -> int:
        """The socket's file descriptor (for a selector), -1 once closed."""
        return -1 if self._sock is None else self._sock.fileno()

    def wait(self, timeout: float) -> bool:
        """Block until a datagram is queued or ``timeout`` (s, microsecond resolution:
        ``select``) passes; True if one is. The next :meth:`poll` then reads it without a
        readiness check first: one system call less (~1.8 us here) between a packet and
        the tick that uses it. Raises RuntimeError once closed."""
        if self._sock is None:
            raise RuntimeError(f"{self._url}: wait() on a closed listener")
        self._queued = bool(select.select(self._fds, (), (), timeout if timeout > 0.0
                                          else 0.0)[0])
        return self._queued

    def _source(self, addr: tuple[Any, ...]) -> str:
        src = self._sources.get(addr)
        if src is None:
            host = addr[0]
            src = f"[{host}]:{addr[1]}" if ":" in host else f"{host}:{addr[1]}"
            if len(self._sources) >= _SOURCE_CACHE_LIMIT:
                self._sources.clear()
            self._sources[addr] = src
        return src

    def poll(self, max_packets: int | None = None) -> list[Packet]:
        """Drain the datagrams queued now, without blocking.

        Parameters
        ----------
        max_packets : int, optional
            Read at most this many datagrams (accepted or dropped); default the
            listener's ``max_packets``. What is left stays queued for the next poll.

        Returns
        -------
        list of Packet
            Accepted packets, oldest first (``[]`` when nothing is queued); with
            ``latest_only``, at most one: the newest.

        Raises
        ------
        RuntimeError
            The listener is closed.
        ValueError
            ``max_packets`` is not a positive integer.
        """
        sock = self._sock
        if sock is None or max_packets is not None:
            limit = self._limit(max_packets)  # raises when closed or for a bad bound
        else:
            limit = self._max_packets
        assert sock is not None
        max_size = self._max_size
        bufsize = max_size + 1 if max_size < _RECVFROM_MAX_SIZE else 0
        recvfrom, buf, view = sock.recvfrom, self._buf, self._view
        allowed, clock, stats = self._allowed, self._clock, self._stats
        latest_only, ready, sources = self._latest_only, self._ready, self._sources
        out: list[Packet] = []
        newest: tuple[bytes, float, tuple[Any, ...]] | None = None  # latest_only: one Packet
        queued, self._queued = self._queued, False  # wait() saw a datagram
        for _ in range(limit):
            if queued:
                queued = False
            elif ready is not None and not ready(0):
                break
            try:
                if bufsize:
                    # a bytes object of bufsize, shrunk in place to the datagram: ~1 us
                    # cheaper than recvfrom_into the buffer and a copy of its first n bytes
                    data, addr = recvfrom(bufsize)
                else:  # a huge max_size: no allocation of that size per datagram
                    n, addr = sock.recvfrom_into(buf)
                    data = bytes(view[:n])
            except BlockingIOError:
                break
            except OSError as exc:
                if exc.errno == errno.EMSGSIZE or getattr(exc, "winerror", 0) == _WSAEMSGSIZE:
                    stats.received += 1
                    stats.dropped_size += 1
                    continue
                stats.errors += 1
                break
            t_recv = clock()
            stats.received += 1
            if len(data) > max_size:
                stats.dropped_size += 1
                continue
            if allowed is not None and addr[0] not in allowed:
                stats.dropped_source += 1
                continue
            stats.accepted += 1
            if latest_only:
                if newest is not None:
                    stats.superseded += 1
                newest = (data, t_recv, addr)
                continue
            source = sources.get(addr)
            out.append(_new_packet(data, t_recv,
                                   source if source is not None else self._source(addr)))
        if newest is not None:
            data, t_recv, addr = newest
            source = sources.get(addr)
            out.append(_new_packet(data, t_recv, source if source is not None
                                   else self._source(addr)))
        return out

    def close(self) -> None:
        """Close the socket; further polls raise, further closes do nothing."""
        sock, self._sock = self._sock, None
        if sock is not None:
            self._ready = None
            sock.close()
            self._view.release()


# ---------------------------------------------------------------------------------------
# ZeroMQ
# ---------------------------------------------------------------------------------------


class _ZmqListener(_ListenerBase):
    """A non-blocking ZeroMQ receiving socket (SUB or PULL), single-frame messages."""

    _kind: int
    _scheme: str

    def __init__(
        self,
        host: str,
        port: int,
        *,
        bind: bool = False,
        allow_remote: bool = False,
        conflate: bool = False,
        allowed_sources: Iterable[str] | None = None,
        max_size: int = DEFAULT_ZMQ_MAX_SIZE,
        maxmsgsize: int | None = None,
        rcvhwm: int | None = None,
        latest_only: bool = False,
        max_packets: int = DEFAULT_MAX_PACKETS,
        context: zmq.Context[Any] | None = None,
        clock: Callable[[], float] = time.monotonic,
        _configure: Callable[[zmq.Socket[Any]], None] | None = None,
    ) -> None:
        self._sock: zmq.Socket[Any] | None = None
        self._max_size = _check_max_size(max_size)
        self._max_packets = _check_max_packets(max_packets)
        self._allowed = _allowlist(allowed_sources)
        self._latest_only = bool(latest_only)
        self._clock = clock
        self._stats = ListenerStats()
        self._bind = bool(bind)
        self._conflate = bool(conflate)
        _check_port(port, allow_zero=self._bind)
        if maxmsgsize is None:
            maxmsgsize = max_size
        elif isinstance(maxmsgsize, bool) or not isinstance(maxmsgsize, int) or maxmsgsize < -1:
            raise ValueError(f"maxmsgsize must be an integer >= -1, got {maxmsgsize!r}")
        if not host:
            raise ValueError("host is missing: give an address, e.g. 127.0.0.1")
        if host == "localhost":
            host = "127.0.0.1"
        if self._bind:
            if not _is_loopback(host) and not allow_remote:
                raise _remote_error(host, f"the {self._scheme} listener")
        elif host == "*":
            raise ValueError("host '*' (all interfaces) only makes sense with bind=True")
        ipv6 = ":" in host
        endpoint = f"tcp://[{host}]:{port}" if ipv6 else f"tcp://{host}:{port}"

        ctx = context if context is not None else zmq.Context.instance()
        sock = ctx.socket(self._kind)
        try:
            sock.setsockopt(zmq.LINGER, 0)
            sock.setsockopt(zmq.MAXMSGSIZE, maxmsgsize)
            if ipv6:
                sock.setsockopt(zmq.IPV6, 1)
            if rcvhwm is not None:
                sock.setsockopt(zmq.RCVHWM, rcvhwm)
            if self._conflate:
                sock.setsockopt(zmq.CONFLATE, 1)  # before bind/connect
            if _configure is not None:
                _configure(sock)
            if self._bind:
                sock.bind(endpoint)
                endpoint = sock.getsockopt_string(zmq.LAST_ENDPOINT)
            else:
                sock.connect(endpoint)
        except BaseException:
            sock.close(linger=0)
            raise
        self._sock = sock
        self._endpoint = endpoint
        self._poll_items = [(sock, zmq.POLLIN)]
        mode = "?bind=1" if self._bind else ""
        self._url = f"{self._scheme}://{endpoint.removeprefix('tcp://')}{mode}"

    @property
    def endpoint(self) -> str:
        """The ZeroMQ endpoint, ``tcp://host:port`` (the bound port when binding)."""
        return self._endpoint

    @property
    def port(self) -> int:
        """The port bound or connected to."""
        return int(self._endpoint.rsplit(":", 1)[1])

    @property
    def max_size(self) -> int:
        """Largest accepted message (bytes)."""
        return self._max_size

    @property
    def socket(self) -> zmq.Socket[Any]:
        """The underlying ZeroMQ socket (for a ``zmq.Poller``); raises once closed."""
        if self._sock is None:
            raise RuntimeError(f"{self._url}: the listener is closed")
        return self._sock

    def poll(self, max_packets: int | None = None) -> list[Packet]:
        """Drain the messages queued now, without blocking.

        Parameters
        ----------
        max_packets : int, optional
            Read at most this many messages (accepted or dropped); default the
            listener's ``max_packets``.

        Returns
        -------
        list of Packet
            Accepted single-frame messages, oldest first (``[]`` when nothing is
            queued); with ``latest_only``, at most one: the newest.

        Raises
        ------
        RuntimeError
            The listener is closed.
        ValueError
            ``max_packets`` is not a positive integer.
        """
        limit = self._limit(max_packets)
        sock = self._sock
        assert sock is not None
        items, max_size, allowed = self._poll_items, self._max_size, self._allowed
        clock, stats, latest_only = self._clock, self._stats, self._latest_only
        zmq_poll, noblock, zmq_error = zmq.zmq_poll, zmq.NOBLOCK, zmq.ZMQError
        out: list[Packet] = []
        for _ in range(limit):
            try:
                # a zero-timeout poll costs ~2 us where a recv raising Again costs ~6 us
                if not zmq_poll(items, 0):
                    break
                frame = sock.recv(noblock, copy=False)
            except zmq.Again:
                break
            except zmq_error:
                stats.errors += 1
                break
            t_recv = clock()
            stats.received += 1
            if frame.more:
                stats.dropped_multipart += 1
                if not self._discard_rest(sock):
                    break
                continue
            if len(frame) > max_size:
                stats.dropped_size += 1
                continue
            try:
                source = frame.get("Peer-Address")
            except zmq_error:
                source = self._endpoint
            if allowed is not None and source not in allowed:
                stats.dropped_source += 1
                continue
            stats.accepted += 1
            packet = _new_packet(frame.bytes, t_recv, source)
            if latest_only and out:
                stats.superseded += 1
                out[0] = packet
            else:
                out.append(packet)
        return out

    def _discard_rest(self, sock: zmq.Socket[Any]) -> bool:
        """Read and drop the remaining frames of a multipart message (all queued already)."""
        more = True
        while more:
            try:
                frame = sock.recv(zmq.NOBLOCK, copy=False)
            except zmq.ZMQError:
                self._stats.errors += 1
                return False
            more = frame.more
        return True

    def close(self) -> None:
        """Close the socket (linger 0); further polls raise, further closes do nothing."""
        sock, self._sock = self._sock, None
        if sock is not None:
            self._poll_items = []
            sock.close(linger=0)


class ZmqSubListener(_ZmqListener):
    """A ZeroMQ SUB socket; connects to a publisher (or binds, for publishers that connect).

    Parameters
    ----------
    host : str
        Publisher address to connect to or, with ``bind``, interface to bind (``*``
        binds all, which needs ``allow_remote``).
    port : int
        TCP port; 0 binds an ephemeral port (only with ``bind``).
    topic : bytes or str
        Subscription prefix; ``b""`` (the default) subscribes to everything. The prefix is
        part of the single frame (ZeroMQ matches on the first bytes of the message).
    bind : bool
        Bind instead of connecting.
    allow_remote : bool
        Permit binding a non-loopback interface.
    conflate : bool
        Set ``ZMQ_CONFLATE``: libzmq keeps only the newest message (single-frame
        messages only, see the module docstring).
    allowed_sources : iterable of str, optional
        Peer IPs to accept; messages from any other peer are dropped and counted.
    max_size : int
        Largest accepted message (bytes); longer ones are dropped and counted.
    maxmsgsize : int, optional
        ``ZMQ_MAXMSGSIZE``; default ``max_size``; ``-1`` for no libzmq limit.
    rcvhwm : int, optional
        ``ZMQ_RCVHWM`` (messages); libzmq's default (1000) when ``None``.
    latest_only : bool
        Make :meth:`poll` drain the queue and return only the newest message.
    max_packets : int
        Default bound on the messages one poll reads.
    context : zmq.Context, optional
        Context to use; the process-wide ``zmq.Context.instance()`` by default.
    clock : callable, optional
        Receive-time clock; ``time.monotonic``.
    """

    _kind = zmq.SUB
    _scheme = "zmq+sub"

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int = 0,
        *,
        topic: bytes | str = b"",
        **options: Any,
    ) -> None:
        if isinstance(topic, str):
            topic = topic.encode()
        if not isinstance(topic, bytes):
            raise ValueError(f"topic must be bytes or str, got {topic!r}")
        self._topic = topic

        def subscribe(sock: zmq.Socket[Any]) -> None:
            sock.setsockopt(zmq.SUBSCRIBE, topic)

        super().__init__(host, port, _configure=subscribe, **options)

    @property
    def topic(self) -> bytes:
        """The subscription prefix (``b""``: everything)."""
        return self._topic


class ZmqPullListener(_ZmqListener):
    """A ZeroMQ PULL socket; same parameters as :class:`ZmqSubListener` without ``topic``."""

    _kind = zmq.PULL
    _scheme = "zmq+pull"

    def __init__(self, host: str = "127.0.0.1", port: int = 0, **options: Any) -> None:
        super().__init__(host, port, **options)


# ---------------------------------------------------------------------------------------
# URL factory
# ---------------------------------------------------------------------------------------

_SCHEMES: dict[str, type[_ListenerBase]] = {
    "udp": UdpListener,
    "zmq+sub": ZmqSubListener,
    "zmq+pull": ZmqPullListener,
}
_BOOL_OPTIONS = frozenset({"latest_only", "bind", "conflate"})
_INT_OPTIONS = frozenset({"max_size", "max_packets", "rcvbuf", "maxmsgsize", "rcvhwm"})
_QUERY_OPTIONS: dict[str, frozenset[str]] = {
    "udp": frozenset({"latest_only", "max_size", "max_packets", "rcvbuf", "allowed_sources"}),
    "zmq+pull": frozenset(
        {"latest_only", "max_size", "max_packets", "allowed_sources", "bind", "conflate"}
        | {"maxmsgsize", "rcvhwm"}
    ),
}
_QUERY_OPTIONS["zmq+sub"] = _QUERY_OPTIONS["zmq+pull"] | {"topic"}


def _query_value(url: str, key: str, raw: str) -> Any:
    if key in _BOOL_OPTIONS:
        low = raw.lower()
        if low in _TRUE:
            return True
        if low in _FALSE:
            return False
        raise ValueError(f"{url}: query option {key}={raw!r} is not a boolean (1/0)")
    if key in _INT_OPTIONS:
        try:
            return int(raw)
        except ValueError:
            raise ValueError(f"{url}: query option {key}={raw!r} is not an integer") from None
    if key == "allowed_sources":
        return [s for s in raw.split(",") if s.strip()]
    return raw


def open_listener(url: str, **options: Any) -> Listener:
    """Open the listener a URL names.

    Parameters
    ----------
    url : str
        ``udp://HOST:PORT``, ``zmq+sub://HOST:PORT`` or ``zmq+pull://HOST:PORT``, with
        optional query options (see the module docstring), e.g.
        ``zmq+sub://*:5556?bind=1&conflate=1``. IPv6 hosts go in brackets.
    **options
        Keyword arguments of the listener class (``allow_remote``, ``allowed_sources``,
        ``latest_only``, ``context``...). ``allow_remote`` is only accepted here, never
        from the URL, so that listening beyond loopback is always an explicit decision.

    Returns
    -------
    Listener
        A :class:`UdpListener`, :class:`ZmqSubListener` or :class:`ZmqPullListener`.

    Raises
    ------
    ValueError
        The URL is malformed (the message names the wrong part: scheme, host, port, path,
        query option), an option is given both in the URL and as a keyword, or the
        listener refuses its arguments (non-loopback bind without ``allow_remote``).
    """
    if not isinstance(url, str):
        raise ValueError(f"listener URL must be a string, got {url!r}")
    try:
        parts = urlsplit(url.strip())
    except ValueError as exc:
        raise ValueError(f"{url!r}: malformed URL ({exc})") from None
    scheme = parts.scheme.lower()
    cls = _SCHEMES.get(scheme)
    if cls is None:
        known = ", ".join(f"{s}://" for s in _SCHEMES)
        raise ValueError(f"{url!r}: scheme {parts.scheme!r} is not one of {known}")
    if parts.username is not None or parts.password is not None:
        raise ValueError(f"{url!r}: user info (user@) is not supported")
    if parts.path not in ("", "/"):
        raise ValueError(f"{url!r}: path {parts.path!r} is not expected (only host:port)")
    if parts.fragment:
        raise ValueError(f"{url!r}: fragment #{parts.fragment} is not expected")
    host = parts.hostname
    if not host:
        raise ValueError(f"{url!r}: host is missing (e.g. {scheme}://127.0.0.1:PORT)")
    try:
        port = parts.port
    except ValueError:
        netloc_port = parts.netloc.rpartition(":")[2]
        raise ValueError(f"{url!r}: port {netloc_port!r} is not an integer in 0..65535") from None
    if port is None:
        raise ValueError(f"{url!r}: port is missing (e.g. {scheme}://{host}:PORT)")

    kwargs: dict[str, Any] = {}
    try:
        query = parse_qsl(parts.query, keep_blank_values=True, strict_parsing=bool(parts.query))
    except ValueError:
        raise ValueError(f"{url!r}: query {parts.query!r} is malformed") from None
    allowed = _QUERY_OPTIONS[scheme]
    for key, raw in query:
        if key == "allow_remote":
            raise ValueError(
                f"{url!r}: query option allow_remote is not read from URLs; pass "
                "allow_remote=True as a keyword to listen beyond loopback"
            )
        if key not in allowed:
            raise ValueError(
                f"{url!r}: query option {key!r} is unknown for {scheme}:// "
                f"(known: {', '.join(sorted(allowed))})"
            )
        if key in kwargs:
            raise ValueError(f"{url!r}: query option {key!r} is given twice")
        kwargs[key] = _query_value(url, key, raw)
    for key, value in options.items():
        if key in kwargs:
            raise ValueError(f"{url!r}: option {key!r} is given both in the URL and as keyword")
        kwargs[key] = value
    listener = cls(host, port, **kwargs)
    return listener  # type: ignore[return-value]
