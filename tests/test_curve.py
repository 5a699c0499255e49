"""The authenticated, encrypted rig link (bridge/rigs/curve.py, ``--curve``, ``cablesim
keys``): real ZeroMQ sockets on loopback, real CURVE handshakes, a real ZAP handler."""

from __future__ import annotations

import json
import os
import select
import shutil
import stat
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import zmq
import zmq.auth

from bridge.cli import main
from bridge.live import rig_link_note
from bridge.rigs import open_rig
from bridge.rigs.curve import check_link, secure_client
from bridge.rigs.zmq_pub import ZmqPubRig, unpack_setpoint
from cdpr.setpoint import CableSetpoint
from replays.recorder import read_metadata
from tests.conftest import free_tcp_port, free_udp_port

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.skipif(not zmq.has("curve"), reason="libzmq without CURVE")


@pytest.fixture
def keys(tmp_path: Path) -> Path:
    folder = tmp_path / "keys"
    assert main(["keys", str(folder)]) == 0
    return folder


def _setpoint(t: float, m: int = 8) -> CableSetpoint:
    return CableSetpoint(t, np.full(m, 1.5), np.zeros(m), np.full(m, 300.0), np.zeros(m),
                         True, "test")


def _sub(ctx: zmq.Context, endpoint: str, folder: Path | None = None,
         client: str = "client") -> zmq.Socket:
    sock = ctx.socket(zmq.SUB)
    sock.setsockopt(zmq.LINGER, 0)
    sock.setsockopt(zmq.SUBSCRIBE, b"")
    if folder is not None:
        secure_client(sock, folder, client)
    sock.connect(endpoint)
    return sock


def _drain(sock: zmq.Socket, timeout_s: float) -> list[bytes]:
    out = []
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if sock.poll(50):
            while True:
                try:
                    out.append(sock.recv(zmq.NOBLOCK))
                except zmq.Again:
                    break
    return out


def test_keys_writes_two_pairs_and_refuses_to_overwrite(keys: Path,
                                                        capsys: pytest.CaptureFixture[str]
                                                        ) -> None:
    names = sorted(p.name for p in keys.iterdir())
    assert names == ["client.key", "client.key_secret", "server.key", "server.key_secret"]
    for name in ("server", "client"):
        public, secret = zmq.auth.load_certificate(keys / f"{name}.key_secret")
        assert len(public) == len(secret) == 40  # z85 of 32 bytes
        assert zmq.auth.load_certificate(keys / f"{name}.key")[0] == public
        assert zmq.auth.load_certificate(keys / f"{name}.key")[1] is None
        assert stat.S_IMODE(os.stat(keys / f"{name}.key_secret").st_mode) == 0o600
        assert zmq.curve_public(secret) == public
    before = (keys / "server.key_secret").read_bytes()
    capsys.readouterr()
    assert main(["keys", str(keys)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "already exist" in err[0]
    assert (keys / "server.key_secret").read_bytes() == before


def test_curve_link_admits_the_certificate_only(keys: Path, tmp_path: Path) -> None:
    """A CURVE PUB on loopback: the client with client.key_secret gets every setpoint, in
    order; a client whose key is not in DIR and a plain SUB get none."""
    port = free_tcp_port()
    rig = ZmqPubRig(f"zmq+pub://127.0.0.1:{port}", curve=str(keys))
    assert rig.link == "curve"
    stranger = tmp_path / "stranger"
    stranger.mkdir()
    zmq.auth.create_certificates(stranger, "client")
    (stranger / "server.key").write_bytes((keys / "server.key").read_bytes())
    ctx = zmq.Context()
    endpoint = f"tcp://127.0.0.1:{port}"
    good = _sub(ctx, endpoint, keys)
    unknown = _sub(ctx, endpoint, stranger)
    plain = _sub(ctx, endpoint)
    try:
        # the slow joiner: publish until the authenticated client hears one
        deadline = time.monotonic() + 20.0
        while not good.poll(20):
            rig.send(_setpoint(0.0))
            assert time.monotonic() < deadline, "the CURVE client never connected"
        _drain(good, 0.2)
        time.sleep(0.3)  # the refused handshakes are done by now
        n = 500
        first = rig._seq
        for i in range(n):
            rig.send(_setpoint(i * 1e-3))
            time.sleep(2e-4)
        got = [unpack_setpoint(m) for m in _drain(good, 1.0)]
        seqs = [seq for seq, _ in got]
        assert seqs == list(range(first, first + n))  # every setpoint, in order
        assert [sp.t for _, sp in got] == [i * 1e-3 for i in range(n)]
        assert _drain(unknown, 0.5) == []
        assert _drain(plain, 0.5) == []
        assert rig._curve is not None and rig._curve.denied >= 1
        assert rig._curve.admitted >= 1
    finally:
        for sock in (good, unknown, plain):
            sock.close()
        ctx.term()
        rig.close()


def test_plain_link_on_a_network_address_is_refused_before_binding(
        capsys: pytest.CaptureFixture[str]) -> None:
    """192.0.2.1 (TEST-NET-1) is on no interface here: binding it would fail with
    EADDRNOTAVAIL, so the one-line --curve refusal shows that no bind was tried."""
    url = "zmq+pub://192.0.2.1:5600"
    with pytest.raises(ValueError, match="--curve"):
        ZmqPubRig(url)
    with pytest.raises(ValueError, match="--curve"):
        open_rig(url)
    code = main(["live", "--listen", f"udp://127.0.0.1:{free_udp_port()}", "--rig", url,
                 "--duration", "1", "--quiet"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert len(err) == 1 and "--curve" in err[0] and "--insecure" in err[0], err
    # the decision itself, for every kind of address
    assert check_link(url, "tcp://0.0.0.0:5600", None, True) == "insecure"
    assert check_link(url, "tcp://127.0.0.1:5600", None, False) == "plain"
    assert check_link(url, "tcp://localhost:5600", None, False) == "plain"
    assert check_link(url, "ipc:///tmp/x.rig", None, False) == "plain"
    assert check_link(url, "tcp://10.0.0.5:5600", "keys", False) == "curve"
    for host in ("0.0.0.0", "10.0.0.5", "rig.local", "[::]"):
        with pytest.raises(ValueError, match="--curve"):
            check_link(url, f"tcp://{host}:5600", None, False)


def test_insecure_is_said_on_every_status_line() -> None:
    class Rig:
        link = "insecure"

    assert "INSECURE" in rig_link_note(Rig())
    Rig.link = "curve"
    assert rig_link_note(Rig()) == ""


def test_curve_needs_a_zmq_rig_and_its_keys(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="zmq\\+pub"):
        open_rig("none", curve=str(tmp_path))
    with pytest.raises(ValueError, match="cablesim keys"):
        ZmqPubRig(f"zmq+pub://127.0.0.1:{free_tcp_port()}", curve=str(tmp_path / "missing"))


def test_live_records_that_the_link_was_authenticated(keys: Path, tmp_path: Path) -> None:
    """``cablesim live --rig zmq+pub://127.0.0.1:P --curve DIR --record``: a CURVE client
    receives the setpoints; the session file says rig_link curve and the server key."""
    port = free_tcp_port()
    mcap = tmp_path / "s.mcap"
    live = subprocess.Popen(
        [sys.executable, "-m", "bridge", "live", "--listen",
         f"udp://127.0.0.1:{free_udp_port()}", "--rig", f"zmq+pub://127.0.0.1:{port}",
         "--curve", str(keys), "--record", str(mcap), "--duration", "3", "--json",
         "--quiet"], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    ctx = zmq.Context()
    good = _sub(ctx, f"tcp://127.0.0.1:{port}", keys)
    try:
        assert live.stderr is not None
        ready, _, _ = select.select([live.stderr], [], [], 120.0)
        assert ready
        got = [unpack_setpoint(m)[0] for m in _drain(good, 2.0)]
        out, err = live.communicate(timeout=60)
    finally:
        good.close()
        ctx.term()
        if live.poll() is None:
            live.kill()
            live.wait()
    assert live.returncode == 0, err[-2000:]
    assert len(got) > 100
    assert got == list(range(got[0], got[0] + len(got)))  # no gap once connected
    summary = json.loads(out.strip().splitlines()[-1])
    assert summary["rig_link"] == "curve"
    meta = read_metadata(mcap)["cablesim"]
    assert meta["rig_link"] == "curve"
    assert meta["rig_server_key"] == zmq.auth.load_certificate(keys / "server.key")[0].decode()


def test_bench_rig_curve_measures_both_links(tmp_path: Path) -> None:
    """``cablesim bench --rig-curve``: each scenario over plain TCP and over CURVE; the
    probe as a CURVE client matches packets like the plain one, and the hop measurement
    got every message of both links (latencies are measured, not asserted)."""
    proc = subprocess.run(
        [sys.executable, "-m", "bridge", "bench", "--json", "--quiet", "--duration", "1.5",
         "--scenarios", "input1k-udp", "--modes", "wake", "--rig-curve", "--no-floor",
         "--no-baseline", "--out", str(tmp_path)],
        cwd=ROOT, capture_output=True, text=True, timeout=400)
    assert proc.returncode == 0, proc.stderr[-2000:]
    result = json.loads(proc.stdout)
    names = [s["name"] for s in result["scenarios"]]
    assert names == ["input1k-udp-wake-tcp", "input1k-udp-wake-curve"], names
    assert [s["rig_link"] for s in result["scenarios"]] == ["plain", "curve"]
    for sc in result["scenarios"]:
        assert 0 < sc["packets_matched"] <= sc["packets_sent"], sc
        assert sc["detail"]["setpoints_received"] > 0.5 * sc["ticks"], sc
    (pair,) = result["curve_vs_plain"]
    assert pair["scenario"] == "input1k-udp-wake"
    assert pair["p50_us"] == pytest.approx(pair["curve_p50_us"] - pair["plain_p50_us"])
    hop = result["curve_hop"]
    for link in ("plain", "curve"):
        assert hop[link]["received"] == hop[link]["expected"] == 3 * 500
        assert 0.0 < hop[link]["p50_us"] <= hop[link]["p99_us"]
        assert hop[link]["cpu_us_per_message"] > 0.0


def _doc_code(language: str) -> str:
    import re

    doc = (ROOT / "docs" / "rig_protocol.md").read_text()
    blocks = re.findall(rf"```{language}\n(.*?)```", doc, re.S)
    assert blocks, f"docs/rig_protocol.md has no {language} block"
    return blocks[-1]


def _send_until(rig: ZmqPubRig, received: list[str], proc: subprocess.Popen[str],
                n: int) -> None:
    """Publish until the subscriber process has printed a line, then ``n`` more."""
    import threading

    assert proc.stdout is not None
    reader = threading.Thread(target=lambda: received.extend(proc.stdout), daemon=True)
    reader.start()
    deadline = time.monotonic() + 30.0
    while not received:
        rig.send(_setpoint(0.0))
        time.sleep(5e-3)
        assert time.monotonic() < deadline, "the documented subscriber never got one"
    for i in range(n):
        rig.send(_setpoint(1.0 + i * 1e-3))
        time.sleep(5e-4)
    time.sleep(0.5)


def test_documented_python_subscriber_receives_setpoints(keys: Path) -> None:
    """The Python block of docs/rig_protocol.md, run as written (endpoint and a bounded
    loop substituted), in the folder holding client.key_secret and server.key."""
    port = free_tcp_port()
    rig = ZmqPubRig(f"zmq+pub://127.0.0.1:{port}", curve=str(keys))
    code = _doc_code("python").replace("tcp://bridge-host:5600", f"tcp://127.0.0.1:{port}")
    code = code.replace("while True:\n    seq, setpoint = unpack_setpoint(sub.recv())",
                        "sub.setsockopt(zmq.RCVTIMEO, 2000)\nwhile True:\n"
                        "    seq, setpoint = unpack_setpoint(sub.recv())\n"
                        "    print(seq, setpoint.t, flush=True)")
    proc = subprocess.Popen([sys.executable, "-c", code], cwd=keys, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            env={**os.environ, "PYTHONPATH": str(ROOT)})
    lines: list[str] = []
    try:
        _send_until(rig, lines, proc, 200)
    finally:
        proc.wait(10)  # the 2 s receive timeout ends it
        rig.close()
    times = [float(line.split()[1]) for line in lines if float(line.split()[1]) >= 1.0]
    assert times == [1.0 + i * 1e-3 for i in range(200)]


@pytest.mark.skipif(not (Path("/usr/include/zmq.h").exists() and shutil.which("cc")),
                    reason="needs a C compiler and libzmq's header (libzmq3-dev)")
def test_documented_c_subscriber_receives_setpoints(keys: Path, tmp_path: Path) -> None:
    """The C block of docs/rig_protocol.md, compiled against libzmq, gets the CURVE
    link's setpoints in order."""
    source = tmp_path / "rig_sub.c"
    source.write_text(_doc_code("c"))
    binary = tmp_path / "rig_sub"
    subprocess.run(["cc", "-Wall", "-O2", str(source), "-o", str(binary), "-lzmq"],
                   check=True, capture_output=True, timeout=120)
    port = free_tcp_port()
    rig = ZmqPubRig(f"zmq+pub://127.0.0.1:{port}", curve=str(keys))
    proc = subprocess.Popen([str(binary), f"tcp://127.0.0.1:{port}"], cwd=keys, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    lines: list[str] = []
    try:
        _send_until(rig, lines, proc, 200)
    finally:
        proc.terminate()
        proc.wait(10)
        rig.close()
    seqs = [int(line.split()[1]) for line in lines]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))
    assert sum("t=1." in line for line in lines) == 200
    assert all("8 cables, tension[0] 300.0 N" in line for line in lines)
