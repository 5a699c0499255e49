"""Listeners on real loopback sockets: UDP datagrams and ZeroMQ SUB/PULL messages."""

from __future__ import annotations

import os
import socket
import threading
import time
from collections.abc import Callable, Iterator

import pytest
import zmq
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from bridge.listeners import (
    Listener,
    ListenerStats,
    Packet,
    UdpListener,
    ZmqPullListener,
    ZmqSubListener,
    open_listener,
)

DEADLINE = 2.0  # s, bound on every wait for delivery


def _udp_sender(host: str = "127.0.0.1") -> socket.socket:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind((host, 0))
    return sock


def _can_bind(host: str, family: socket.AddressFamily = socket.AF_INET) -> bool:
    try:
        with socket.socket(family, socket.SOCK_DGRAM) as s:
            s.bind((host, 0))
    except OSError:
        return False
    return True


HAVE_127_0_0_2 = _can_bind("127.0.0.2")
NO_127_0_0_2 = "127.0.0.2 is not usable on this loopback (only Linux routes all of 127/8)"


def _drain(
    listener: Listener, until: Callable[[list[Packet]], bool]
) -> tuple[list[Packet], list[int]]:
    """Poll until ``until(packets so far)`` or DEADLINE; return the packets and the length
    of each non-empty poll."""
    packets: list[Packet] = []
    sizes: list[int] = []
    end = time.monotonic() + DEADLINE
    while True:
        got = listener.poll()
        packets += got
        if got:
            sizes.append(len(got))
        if until(packets) or time.monotonic() > end:
            return packets, sizes
        time.sleep(0.001)


def _stats_add_up(s: ListenerStats) -> None:
    assert s.received == s.accepted + s.dropped_size + s.dropped_source + s.dropped_multipart
    assert 0 <= s.superseded <= s.accepted
    assert s.errors == 0


def _returns_without_blocking(listener: Listener) -> list[Packet]:
    """Poll in a thread; a blocking poll would leave the thread alive (bounded join)."""
    result: list[list[Packet]] = []
    thread = threading.Thread(target=lambda: result.append(listener.poll()), daemon=True)
    thread.start()
    thread.join(timeout=DEADLINE)
    assert not thread.is_alive(), "poll() blocked on an empty socket"
    return result[0]


# ---------------------------------------------------------------------------------------
# UDP
# ---------------------------------------------------------------------------------------


@pytest.fixture
def sender() -> Iterator[socket.socket]:
    sock = _udp_sender()
    yield sock
    sock.close()


def test_udp_receives_all_in_order_with_monotonic_times(sender: socket.socket) -> None:
    n = 200
    with UdpListener() as lst:
        assert lst.host == "127.0.0.1" and lst.port > 0
        assert lst.url == f"udp://127.0.0.1:{lst.port}"
        t0 = time.monotonic()
        for i in range(n):
            sender.sendto(b"pkt-%03d" % i, lst.address)
        packets, _ = _drain(lst, lambda _: lst.stats.received >= n)
        t1 = time.monotonic()
    assert [p.data for p in packets] == [b"pkt-%03d" % i for i in range(n)]
    times = [p.t_recv for p in packets]
    assert times == sorted(times)
    assert t0 <= times[0] and times[-1] <= t1
    assert {p.source for p in packets} == {f"127.0.0.1:{sender.getsockname()[1]}"}
    assert lst.stats.as_dict() == {
        "received": n,
        "accepted": n,
        "dropped_size": 0,
        "dropped_source": 0,
        "superseded": 0,
        "errors": 0,
        "dropped_multipart": 0,
    }


def test_udp_oversize_dropped_and_counted_exactly(sender: socket.socket) -> None:
    sizes = [0, 1, 99, 100, 101, 200, 5000, 100, 65000]
    with UdpListener(max_size=100) as lst:
        for i, size in enumerate(sizes):
            sender.sendto(bytes([i]) * size, lst.address)
        packets, _ = _drain(lst, lambda _: lst.stats.received >= len(sizes))
    assert [p.data for p in packets] == [bytes([i]) * s for i, s in enumerate(sizes) if s <= 100]
    assert lst.stats.received == len(sizes)
    assert lst.stats.accepted == 5
    assert lst.stats.dropped_size == 4
    _stats_add_up(lst.stats)


@pytest.mark.parametrize("max_size", [0, 100, 65535, 70000])
def test_udp_size_limit_is_exact_on_both_read_paths(sender: socket.socket,
                                                    max_size: int) -> None:
    """Below 64 KiB a poll reads each datagram into its own bytes (``recvfrom``), above it
    into the listener's buffer: the same packets (bytes, unchanged), the same counts."""
    big = min(max_size + 1, 65507)  # the largest IPv4 UDP payload
    sizes = [0, max_size, big, 3, max_size]
    sizes = [n for n in sizes if n <= 65507]
    with UdpListener(max_size=max_size, rcvbuf=1 << 20) as lst:
        for i, size in enumerate(sizes):
            sender.sendto(bytes([i + 1]) * size, lst.address)
        packets, _ = _drain(lst, lambda _: lst.stats.received >= len(sizes))
    want = [bytes([i + 1]) * n for i, n in enumerate(sizes) if n <= max_size]
    assert [p.data for p in packets] == want
    assert all(type(p.data) is bytes and type(p) is Packet for p in packets)
    assert lst.stats.accepted == len(want)
    assert lst.stats.dropped_size == len(sizes) - len(want)
    _stats_add_up(lst.stats)


def test_udp_packets_equal_the_dataclass_and_stay_frozen(sender: socket.socket) -> None:
    """Packets are built through their slots: equal to ``Packet(...)``, hashable, frozen;
    with and without ``latest_only``."""
    for latest_only in (False, True):
        with UdpListener(latest_only=latest_only) as lst:
            sender.sendto(b"one", lst.address)
            sender.sendto(b"two", lst.address)
            packets, _ = _drain(lst, lambda _: lst.stats.received >= 2)
        source = f"127.0.0.1:{sender.getsockname()[1]}"
        data = [b"two"] if latest_only else [b"one", b"two"]
        assert len(packets) == len(data)  # loopback: both queued before the first poll
        assert packets == [Packet(d, p.t_recv, source)
                           for d, p in zip(data, packets, strict=True)]
        assert len({hash(p) for p in packets}) == len(packets)
        with pytest.raises(AttributeError):
            packets[0].data = b"x"  # type: ignore[misc]
        assert repr(packets[0]).startswith("Packet(data=b")


@pytest.mark.skipif(not HAVE_127_0_0_2, reason=NO_127_0_0_2)
def test_udp_source_allowlist(sender: socket.socket) -> None:
    other = _udp_sender("127.0.0.2")
    try:
        with UdpListener(allowed_sources={"127.0.0.1"}) as lst:
            for i in range(10):
                (sender if i % 3 else other).sendto(b"%d" % i, lst.address)
            packets, _ = _drain(lst, lambda _: lst.stats.received >= 10)
    finally:
        other.close()
    assert [p.data for p in packets] == [b"%d" % i for i in range(10) if i % 3]
    assert all(p.source.startswith("127.0.0.1:") for p in packets)
    assert lst.stats.dropped_source == 4
    assert lst.stats.accepted == 6
    _stats_add_up(lst.stats)


def test_udp_latest_only_returns_newest_and_counts_superseded(sender: socket.socket) -> None:
    n = 50
    with UdpListener(latest_only=True) as lst:
        assert lst.latest_only
        for i in range(n):
            sender.sendto(b"state-%02d" % i, lst.address)
        packets, sizes = _drain(lst, lambda _: lst.stats.received >= n)
    assert all(size == 1 for size in sizes)
    assert packets[-1].data == b"state-%02d" % (n - 1)
    assert lst.stats.accepted == n
    assert lst.stats.superseded == n - len(packets)
    assert lst.stats.delivered == len(packets)
    _stats_add_up(lst.stats)


def test_udp_max_packets_bounds_one_poll(sender: socket.socket) -> None:
    with UdpListener(max_packets=4) as lst:
        for i in range(10):
            sender.sendto(b"%d" % i, lst.address)
        first: list[Packet] = []
        end = time.monotonic() + DEADLINE
        while not first and time.monotonic() < end:
            first = lst.poll(max_packets=3)
        assert 1 <= len(first) <= 3
        rest, sizes = _drain(lst, lambda _: lst.stats.received >= 10)
        assert all(size <= 4 for size in sizes)
    assert [p.data for p in first + rest] == [b"%d" % i for i in range(10)]
    with pytest.raises(ValueError, match="max_packets"):
        UdpListener(max_packets=0)


def test_udp_wait_then_poll_reads_what_wait_saw(sender: socket.socket) -> None:
    """wait() times out without input and returns True on it; the poll after it reads
    without a readiness check first and still drains to the newest (latest_only), and a
    poll that finds nothing after a True wait returns [] without blocking."""
    with UdpListener(latest_only=True) as lst:
        t0 = time.monotonic()
        assert lst.wait(0.02) is False
        assert time.monotonic() - t0 >= 0.015
        for i in range(3):
            sender.sendto(b"s%d" % i, lst.address)
        end = time.monotonic() + DEADLINE
        while not lst.wait(0.05) and time.monotonic() < end:
            pass
        time.sleep(0.05)  # all three queued
        packets = lst.poll()
        assert [p.data for p in packets] == [b"s2"]
        assert lst.stats.superseded == 2 and lst.stats.accepted == 3
        assert lst.wait(0.0) is False and lst.poll() == []
        sender.sendto(b"x", lst.address)
        assert lst.wait(DEADLINE)
        assert [p.data for p in lst.poll()] == [b"x"]
        assert lst.poll() == []
        _stats_add_up(lst.stats)
    with pytest.raises(RuntimeError, match="closed"):
        lst.wait(0.0)


def test_udp_empty_poll_returns_at_once() -> None:
    with UdpListener() as lst:
        assert os.get_blocking(lst.fileno()) is False
        assert _returns_without_blocking(lst) == []
        assert lst.poll() == []
        assert lst.stats.received == 0 and lst.stats.errors == 0


@pytest.mark.parametrize("host", ["0.0.0.0", "::", "8.8.8.8"])
def test_udp_non_loopback_needs_allow_remote(host: str) -> None:
    with pytest.raises(ValueError, match="allow_remote"):
        UdpListener(host, 0)
    shown = f"[{host}]" if ":" in host else host
    with pytest.raises(ValueError, match="allow_remote"):
        open_listener(f"udp://{shown}:0")


def test_udp_allow_remote_is_never_read_from_the_url() -> None:
    with pytest.raises(ValueError, match="allow_remote"):
        open_listener("udp://0.0.0.0:0?allow_remote=1")


def test_udp_rcvbuf_and_close() -> None:
    lst = UdpListener(rcvbuf=128 * 1024)
    assert lst.rcvbuf >= 64 * 1024  # Linux doubles the request; others may cap it
    assert isinstance(lst, Listener)
    lst.close()
    lst.close()
    assert lst.closed and lst.fileno() == -1
    with pytest.raises(RuntimeError, match="closed"):
        lst.poll()


@pytest.mark.skipif(not _can_bind("::1", socket.AF_INET6), reason="no IPv6 loopback here")
def test_udp_ipv6_loopback() -> None:
    with (
        open_listener("udp://[::1]:0") as lst,
        socket.socket(socket.AF_INET6, socket.SOCK_DGRAM) as s,
    ):
        assert lst.url.startswith("udp://[::1]:")
        s.sendto(b"six", ("::1", lst.port))
        packets, _ = _drain(lst, lambda _: lst.stats.received >= 1)
    assert [p.data for p in packets] == [b"six"]
    assert packets[0].source.startswith("[::1]:")


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    datagrams=st.lists(st.binary(min_size=0, max_size=2000), max_size=30),
    latest_only=st.booleans(),
)
def test_udp_random_datagrams_never_raise_and_stats_add_up(
    datagrams: list[bytes], latest_only: bool
) -> None:
    with UdpListener(max_size=1000, latest_only=latest_only) as lst, _udp_sender() as tx:
        for d in datagrams:
            tx.sendto(d, lst.address)
        packets, sizes = _drain(lst, lambda _: lst.stats.received >= len(datagrams))
    fitting = [d for d in datagrams if len(d) <= 1000]
    s = lst.stats
    assert s.received == len(datagrams)
    assert s.accepted == len(fitting)
    assert s.dropped_size == len(datagrams) - len(fitting)
    _stats_add_up(s)
    if latest_only:
        assert all(size == 1 for size in sizes)
        assert s.superseded == s.accepted - len(packets)
        if fitting:
            assert packets[-1].data == fitting[-1]
    else:
        assert [p.data for p in packets] == fitting


# ---------------------------------------------------------------------------------------
# URLs
# ---------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("url", "part"),
    [
        ("tcp://127.0.0.1:5000", "scheme"),
        ("127.0.0.1:5000", "scheme"),
        ("udp://127.0.0.1", "port is missing"),
        ("udp://127.0.0.1:99999", "port '99999'"),
        ("udp://127.0.0.1:abc", "port 'abc'"),
        ("udp://:5000", "host is missing"),
        ("udp://127.0.0.1:0/poses", "path"),
        ("udp://127.0.0.1:0#x", "fragment"),
        ("udp://me@127.0.0.1:0", "user"),
        ("udp://127.0.0.1:0?foo=1", "'foo'"),
        ("udp://127.0.0.1:0?topic=a", "'topic'"),
        ("udp://127.0.0.1:0?latest_only=maybe", "latest_only"),
        ("udp://127.0.0.1:0?max_size=big", "max_size"),
        ("udp://127.0.0.1:0?max_size=-1", "max_size"),
        ("udp://127.0.0.1:0?allowed_sources=nope", "allowed_sources"),
        ("zmq+sub://127.0.0.1:0", "port 0"),
        ("zmq+pull://*:5555", "bind"),
        ("zmq+sub://*:5555?bind=1", "allow_remote"),
        ("zmq+pull://0.0.0.0:0?bind=1", "allow_remote"),
        ("zmq+sub://127.0.0.1:5555?bind=2", "bind"),
    ],
)
def test_bad_urls_name_the_wrong_part(url: str, part: str) -> None:
    with pytest.raises(ValueError, match=part.replace("?", r"\?")):
        open_listener(url)


def test_url_options_and_keyword_conflicts() -> None:
    with open_listener("udp://localhost:0?latest_only=1&max_size=512&max_packets=8") as lst:
        assert isinstance(lst, UdpListener)
        assert lst.latest_only and lst.max_size == 512 and lst.host == "127.0.0.1"
    with pytest.raises(ValueError, match="both"):
        open_listener("udp://127.0.0.1:0?latest_only=1", latest_only=False)


# ---------------------------------------------------------------------------------------
# ZeroMQ
# ---------------------------------------------------------------------------------------


_OPEN: list[zmq.Socket] = []


@pytest.fixture
def ctx() -> Iterator[zmq.Context]:
    """A private context; the test's own sockets (from ``_socket``) are closed after it."""
    context = zmq.Context()
    yield context
    while _OPEN:
        _OPEN.pop().close(linger=0)
    context.destroy(linger=0)


def _socket(ctx: zmq.Context, kind: int) -> zmq.Socket:
    sock = ctx.socket(kind)
    sock.setsockopt(zmq.LINGER, 0)
    sock.setsockopt(zmq.SNDTIMEO, int(DEADLINE * 1000))  # bounded sends
    _OPEN.append(sock)
    return sock


def _sync_sub(lst: Listener, pub: zmq.Socket, message: bytes = b"sync") -> None:
    """Publish until the subscription is live (the slow-joiner gap), then drain."""
    end = time.monotonic() + DEADLINE
    while not lst.poll():
        assert time.monotonic() < end, "the SUB listener never received anything"
        pub.send(message)
        time.sleep(0.005)
    time.sleep(0.02)
    while lst.poll():
        pass


@pytest.mark.parametrize("listener_binds", [False, True])
def test_zmq_sub_conflate_keeps_only_the_last(ctx: zmq.Context, listener_binds: bool) -> None:
    pub = _socket(ctx, zmq.PUB)
    if listener_binds:
        lst = open_listener("zmq+sub://127.0.0.1:0?bind=1&conflate=1", context=ctx)
        pub.connect(f"tcp://127.0.0.1:{lst.port}")
    else:
        port = pub.bind_to_random_port("tcp://127.0.0.1")
        lst = open_listener(f"zmq+sub://127.0.0.1:{port}?conflate=1", context=ctx)
    with lst:
        assert isinstance(lst, ZmqSubListener)
        assert lst.url.endswith("?bind=1") == listener_binds
        _sync_sub(lst, pub)
        base = lst.stats.accepted
        for i in range(100):
            pub.send(b"msg-%03d" % i)
        time.sleep(0.05)
        packets, sizes = _drain(lst, lambda ps: bool(ps) and ps[-1].data == b"msg-099")
    assert all(size == 1 for size in sizes)
    assert packets[-1].data == b"msg-099"
    assert lst.stats.accepted - base < 100  # libzmq conflated them
    assert len(packets) <= 3  # 1 in practice: the burst has landed within the 50 ms sleep
    assert packets[-1].source == "127.0.0.1"
    _stats_add_up(lst.stats)


@pytest.mark.parametrize("listener_binds", [False, True])
def test_zmq_push_pull_delivers_all_in_order(ctx: zmq.Context, listener_binds: bool) -> None:
    n = 500
    push = _socket(ctx, zmq.PUSH)
    if listener_binds:
        lst = ZmqPullListener("127.0.0.1", 0, bind=True, context=ctx)
        push.connect(lst.endpoint)
    else:
        port = push.bind_to_random_port("tcp://127.0.0.1")
        lst = ZmqPullListener("127.0.0.1", port, context=ctx)
    with lst:
        assert isinstance(lst, Listener)
        for i in range(n):
            push.send(b'{"seq": %d}' % i)
        packets, _ = _drain(lst, lambda _: lst.stats.received >= n)
    assert [p.data for p in packets] == [b'{"seq": %d}' % i for i in range(n)]
    times = [p.t_recv for p in packets]
    assert times == sorted(times)
    assert lst.stats.accepted == n
    _stats_add_up(lst.stats)


def test_zmq_multipart_dropped_and_counted(ctx: zmq.Context) -> None:
    push = _socket(ctx, zmq.PUSH)
    with ZmqPullListener("127.0.0.1", 0, bind=True, context=ctx) as lst:
        push.connect(lst.endpoint)
        push.send(b"one")
        push.send_multipart([b"topic", b"a", b"b"])
        push.send(b"two")
        push.send_multipart([b"x", b"y"])
        push.send(b"three")
        packets, _ = _drain(lst, lambda _: lst.stats.received >= 5)
    assert [p.data for p in packets] == [b"one", b"two", b"three"]
    assert lst.stats.dropped_multipart == 2
    assert lst.stats.received == 5
    _stats_add_up(lst.stats)


def test_zmq_oversize_counted_when_libzmq_limit_is_off(ctx: zmq.Context) -> None:
    push = _socket(ctx, zmq.PUSH)
    with ZmqPullListener(
        "127.0.0.1", 0, bind=True, max_size=100, maxmsgsize=-1, context=ctx
    ) as lst:
        push.connect(lst.endpoint)
        for size in (50, 101, 100, 5000, 0):
            push.send(b"z" * size)
        packets, _ = _drain(lst, lambda _: lst.stats.received >= 5)
    assert [len(p.data) for p in packets] == [50, 100, 0]
    assert lst.stats.dropped_size == 2
    _stats_add_up(lst.stats)


def test_zmq_oversize_cut_by_libzmq_and_the_peer_recovers(ctx: zmq.Context) -> None:
    push = _socket(ctx, zmq.PUSH)
    with ZmqPullListener("127.0.0.1", 0, bind=True, max_size=100, context=ctx) as lst:
        push.connect(lst.endpoint)
        push.send(b"before")
        _drain(lst, lambda _: lst.stats.received >= 1)
        push.send(b"z" * 5000)  # libzmq (MAXMSGSIZE) drops the connection
        got: list[Packet] = []
        end = time.monotonic() + DEADLINE
        while not got and time.monotonic() < end:
            if push.poll(0, zmq.POLLOUT):
                push.send(b"after", zmq.NOBLOCK)
            time.sleep(0.01)
            got = lst.poll()
    assert got and {p.data for p in got} == {b"after"}
    assert lst.stats.dropped_size == 0  # never reached us
    _stats_add_up(lst.stats)


def test_zmq_sub_topic_prefix(ctx: zmq.Context) -> None:
    pub = _socket(ctx, zmq.PUB)
    port = pub.bind_to_random_port("tcp://127.0.0.1")
    with open_listener(f"zmq+sub://127.0.0.1:{port}?topic=pose", context=ctx) as lst:
        assert isinstance(lst, ZmqSubListener) and lst.topic == b"pose"
        _sync_sub(lst, pub, b"pose-sync")
        base = lst.stats.received
        for i in range(10):
            pub.send(b"pose %d" % i)
            pub.send(b"other %d" % i)
        packets, _ = _drain(lst, lambda _: lst.stats.received - base >= 10)
        time.sleep(0.02)
        packets += lst.poll()
    assert [p.data for p in packets] == [b"pose %d" % i for i in range(10)]


def test_zmq_latest_only_without_conflate(ctx: zmq.Context) -> None:
    n = 20
    push = _socket(ctx, zmq.PUSH)
    with ZmqPullListener("127.0.0.1", 0, bind=True, latest_only=True, context=ctx) as lst:
        push.connect(lst.endpoint)
        for i in range(n):
            push.send(b"%d" % i)
        packets, sizes = _drain(lst, lambda _: lst.stats.received >= n)
    assert all(size == 1 for size in sizes)
    assert packets[-1].data == b"%d" % (n - 1)
    assert lst.stats.superseded == n - len(packets)
    _stats_add_up(lst.stats)


@pytest.mark.skipif(not HAVE_127_0_0_2, reason=NO_127_0_0_2)
def test_zmq_source_allowlist(ctx: zmq.Context) -> None:
    good, bad = _socket(ctx, zmq.PUSH), _socket(ctx, zmq.PUSH)
    lst = ZmqPullListener("127.0.0.1", 0, bind=True, allowed_sources=["127.0.0.1"], context=ctx)
    with lst:
        good.connect(lst.endpoint)
        bad.connect(f"tcp://127.0.0.2:0;127.0.0.1:{lst.port}")  # libzmq source-address form
        for i in range(3):
            bad.send(b"bad %d" % i)
            good.send(b"good %d" % i)
        packets, _ = _drain(lst, lambda _: lst.stats.received >= 6)
    assert sorted(p.data for p in packets) == [b"good %d" % i for i in range(3)]
    assert {p.source for p in packets} == {"127.0.0.1"}
    assert lst.stats.dropped_source == 3
    _stats_add_up(lst.stats)


def test_zmq_empty_poll_returns_at_once_and_close(ctx: zmq.Context) -> None:
    sub = ZmqSubListener("127.0.0.1", 0, bind=True, context=ctx)
    pull = ZmqPullListener("127.0.0.1", 1, context=ctx)  # connects to nobody
    for lst in (sub, pull):
        lst.socket.setsockopt(zmq.RCVTIMEO, -1)  # a blocking recv would hang forever
        assert _returns_without_blocking(lst) == []
        lst.close()
        lst.close()
        assert lst.closed
        with pytest.raises(RuntimeError, match="closed"):
            lst.poll()
