"""The latency benchmark: packet-to-setpoint matching, and a short real run of
``cablesim bench --json`` (separate processes on loopback) whose JSON is well formed and
whose counts add up. Latencies are measured, never compared with wall-clock aims here."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tools.latency_bench import BASES, latency_percentiles_us, match_packets, scenarios

ROOT = Path(__file__).resolve().parents[1]


def test_matching_takes_the_first_setpoint_and_counts_the_unmatched() -> None:
    sent = np.arange(1, 11)
    t_send = 100.0 + 1e-3 * sent
    # setpoints in arrival order: none before input, then packets 1, 1 (held), 3, 3, 4,
    # 7, 99 (never sent); 2, 5, 6, 8, 9, 10 were superseded or lost
    valid = np.array([False, True, True, True, True, True, True, True])
    in_seq = np.array([0, 1, 1, 3, 3, 4, 7, 99])
    t_recv = np.array([np.nan, 100.0012, 100.0012, 100.0032, 100.0032, 100.0041, 100.0072,
                       100.02])
    arrival = np.array([100.0, 100.0015, 100.0025, 100.0035, 100.0045, 100.0046, 100.0078,
                        100.03])
    m = match_packets(sent, t_send, valid, in_seq, t_recv, arrival)
    assert m.sent == 10 and m.seq.tolist() == [1, 3, 4, 7]
    np.testing.assert_allclose(m.latency_s, [0.0005, 0.0005, 0.0006, 0.0008], atol=1e-9)
    np.testing.assert_allclose(m.t_recv - m.t_send, [0.0002, 0.0002, 0.0001, 0.0002],
                               atol=1e-9)
    p = latency_percentiles_us(m.latency_s)
    assert 500.0 <= p["p50"] <= p["p90"] <= p["p99"] <= p["p999"] <= p["max"]
    assert abs(p["p50"] - 550.0) < 1e-3 and abs(p["max"] - 800.0) < 1e-3
    assert latency_percentiles_us(np.array([]))["p50"] is None


def test_scenario_list_names_every_base_and_mode() -> None:
    plan = scenarios()
    names = {s.name for s in plan}
    assert len(names) == len(plan) == 2 * len(BASES) - 1  # recording: fixed mode only
    assert {"flood10k-udp-fixed", "flood10k-udp-wake", "record1k-udp-fixed"} <= names
    assert [s.name for s in scenarios(["game60-udp-wake"])] == ["game60-udp-wake"]
    try:
        scenarios(["nope"])
    except ValueError as exc:
        assert "nope" in str(exc)
    else:
        raise AssertionError("an unknown scenario was accepted")


def test_short_bench_run_gives_well_formed_json_with_consistent_counts(tmp_path: Path) -> None:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.run(
        [sys.executable, "-m", "bridge", "bench", "--json", "--quiet", "--duration", "1.5",
         "--scenarios", "input1k-udp,input1k-zmq-wake", "--modes", "fixed,wake",
         "--out", str(tmp_path)],
        cwd=ROOT, env=env, capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stderr[-2000:]
    result = json.loads(proc.stdout)  # only JSON on stdout
    assert list(result)[:3] == ["scenarios", "floor_us", "baseline"]
    assert result["config"]["rig_transport"] == "ipc"  # the default rig hop
    names = [s["name"] for s in result["scenarios"]]
    assert names == ["input1k-udp-fixed", "input1k-udp-wake", "input1k-zmq-wake"], names
    for sc in result["scenarios"]:
        keys = {"name", "transport", "rate_hz", "latency_us", "deadline_misses", "ticks",
                "packets_sent", "packets_matched"}
        assert keys <= set(sc), sc
        assert set(sc["latency_us"]) == {"p50", "p90", "p99", "p999", "max"}
        assert sc["rate_hz"] == 1000.0 and sc["transport"] in ("udp", "zmq")
        # 1.5 s at 1 kHz: about 1500 packets sent (a loaded machine may send a few less)
        assert 1000 <= sc["packets_sent"] <= 1502, sc
        assert 0 < sc["packets_matched"] <= sc["packets_sent"], sc
        assert sc["packets_unmatched"] == sc["packets_sent"] - sc["packets_matched"]
        # every packet the loop read is either used (matched) or superseded
        d = sc["detail"]
        assert sc["packets_matched"] <= d["decoded"] <= d["packets_received"], sc
        assert d["packets_received"] <= sc["packets_sent"], sc
        assert d["latency_min_us"] > 0.0, sc  # positive latency for every matched packet
        lat = sc["latency_us"]
        assert 0.0 < lat["p50"] <= lat["p90"] <= lat["p99"] <= lat["p999"] <= lat["max"]
        assert sc["ticks"] > 0 and 0 <= sc["deadline_misses"] <= sc["ticks"]
        for stage in ("decode", "washout", "setpoint", "publish", "record"):
            s = d["stages_us"][stage]
            assert 0.0 <= s["p50"] <= s["p99"] <= s["max"], (stage, s)
        assert d["jitter_us"]["max"] >= d["jitter_us"]["p50"]
        # the bridge ran the compiled tick (message before objects) on most ticks
        assert d["compiled_ticks"] >= 0.5 * sc["ticks"], d["compiled_ticks"]
    wake = [s for s in result["scenarios"] if s["mode"] == "wake"]
    assert all(s["detail"]["input_ticks"] > 0 for s in wake), wake
    floor = result["floor_us"]
    assert 0.0 < floor["p50"] <= floor["p99"]
    base = result["baseline"]
    assert base["tension_us"]["slsqp_p50"] > 0.0 and base["compute_ratio"] > 0.0
    assert (tmp_path / "latency_hist.png").stat().st_size > 1000
    assert json.loads((tmp_path / "latency_bench.json").read_text())["scenarios"]


def test_rig_url_for_both_transports(tmp_path: Path) -> None:
    from tools.latency_bench import rig_url_for

    assert rig_url_for("ipc", tmp_path, "x") == f"zmq+pub://ipc://{tmp_path.resolve()}/x.rig"
    assert rig_url_for("tcp", tmp_path, "x").startswith("zmq+pub://127.0.0.1:")
    with pytest.raises(ValueError, match="rig-transport"):
        rig_url_for("udp", tmp_path, "x")


@pytest.mark.parametrize("rate_hz", [60.0, 1000.0, 10_000.0])
def test_the_stand_in_game_drives_on_without_a_teleport(rate_hz: float) -> None:
    """The sender's packets over a whole 6 s run, as the bridge decodes them at the send
    rate: the supervisor soft-starts once and then runs at full gain (a drive that started
    over would jump back to its start: a teleport, and a bench of the faded path)."""
    from bridge.decoders.native import NativeDecoder
    from bridge.supervisor import Mode, Supervisor
    from tools.latency_probes import SEQ_OFFSET, STAMP_OFFSET, native_packets

    duration = 6.0
    packets, sample_hz = native_packets(rate_hz, duration)
    assert sample_hz == min(rate_hz, 1000.0) and len(packets) >= duration * sample_hz
    decoder, supervisor = NativeDecoder(), Supervisor()
    per_packet, last = sample_hz / rate_hz, len(packets) - 1
    step = max(1, int(rate_hz // 1000))  # the bridge's 1 kHz ticks see every step-th packet
    gains = []
    for k in range(0, int(duration * rate_hz), step):
        data = bytearray(packets[min(int(k * per_packet), last)])
        t = k / rate_hz
        data[SEQ_OFFSET:SEQ_OFFSET + 4] = (k + 1).to_bytes(4, "little")
        data[STAMP_OFFSET:STAMP_OFFSET + 8] = np.float64(t).tobytes()
        state = decoder.decode(bytes(data), t)
        gains.append(supervisor.update(t, state))
    modes = [e.mode for e in supervisor.events]
    assert Mode.TELEPORT.value not in modes, supervisor.events
    assert supervisor.mode is Mode.RUNNING
    assert gains[-1] == 1.0 and min(gains[len(gains) // 2:]) == 1.0
