"""The safety supervisor's state machine: soft start, pause, signal loss, teleport, e-stop."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from bridge.supervisor import Mode, Supervisor, SupervisorConfig, smootherstep
from washout.messages import VehicleState

DT = 1e-3


def packet(t: float, seq: int, position=(0.0, 0.0, 0.0), paused: bool = False,
           speed: float = 20.0) -> VehicleState:
    return VehicleState(t_recv=t, seq=seq, specific_force=np.array([0.0, 0.0, 9.81]),
                        angular_velocity=np.zeros(3), position=np.array(position, dtype=float),
                        velocity=np.array([speed, 0.0, 0.0]), extra={"paused": paused})


def drive(sup: Supervisor, t0: float, seconds: float, rate_hz: float = 60.0, **kw):
    """Packets at rate_hz held at 1 kHz; yields (t, gain)."""
    out = []
    state = None
    x0 = kw.pop("x0", 0.0)
    for k in range(int(seconds / DT)):
        t = t0 + k * DT
        n = int((t - t0) * rate_hz)
        if state is None or state.seq != n:
            state = packet(t, n, position=(x0 + 20.0 * (t - t0), 0.0, 0.0), **kw)
        out.append((t, sup.update(t, state)))
    return out


def third_derivative_max(g: np.ndarray, dt: float) -> float:
    return float(np.max(np.abs(np.diff(g, 3)))) / dt**3


def test_smootherstep_is_c2() -> None:
    u = np.linspace(0, 1, 10001)
    s = np.array([smootherstep(x) for x in u])
    assert s[0] == 0.0 and s[-1] == 1.0 and np.all(np.diff(s) >= 0)
    d1 = np.gradient(s, u)
    assert abs(d1[0]) < 1e-3 and abs(d1[-1]) < 1e-3 and d1.max() <= 1.875 + 1e-3


def test_soft_start_then_running() -> None:
    sup = Supervisor()
    trace = drive(sup, 0.0, 4.0)
    gains = np.array([g for _, g in trace])
    assert gains[0] == 0.0 and np.all(np.diff(gains) >= -1e-12)
    assert gains[-1] == 1.0 and sup.mode is Mode.RUNNING
    assert [e.mode for e in sup.events] == ["starting", "running"]


def test_signal_loss_parks_within_2_s_with_bounded_jerk() -> None:
    cfg = SupervisorConfig()
    sup = Supervisor(cfg)
    drive(sup, 0.0, 4.0)
    last = packet(4.0, 10_000, position=(80.0, 0.0, 0.0))  # where the drive had got to
    sup.update(4.0, last)
    gains, modes = [], []
    for k in range(1, 4000):
        t = 4.0 + k * DT
        gains.append(sup.update(t, last))  # the same packet again: nothing new arrives
        modes.append(sup.mode)
    lost_at = modes.index(Mode.SIGNAL_LOST)
    assert abs(lost_at * DT - cfg.signal_timeout_s) <= 2 * DT
    gains_arr = np.array(gains)
    assert gains_arr[lost_at + int(cfg.park_s / DT) + 1] == 0.0  # parked within 2 s
    assert third_derivative_max(gains_arr, DT) <= 60.0 / cfg.park_s**3 * 1.01
    assert sup.events[-1].reason.startswith("no valid packet")


def test_pause_washes_out_and_resume_soft_starts() -> None:
    sup = Supervisor()
    drive(sup, 0.0, 4.0)
    paused = drive(sup, 4.0, 3.0, paused=True, x0=80.0)
    assert sup.mode is Mode.PAUSED and paused[-1][1] == 0.0
    resumed = drive(sup, 7.0, 4.0, x0=80.0)
    assert sup.mode is Mode.RUNNING and resumed[-1][1] == 1.0
    assert [e.mode for e in sup.events][-3:] == ["paused", "starting", "running"]


def test_teleport_fades_resets_cueing_and_does_not_follow() -> None:
    sup = Supervisor()
    drive(sup, 0.0, 4.0)
    jumped = drive(sup, 4.0, 5.0, x0=5000.0)  # the car is put back on the track far away
    modes = [e.mode for e in sup.events]
    assert "teleport" in modes
    i = modes.index("teleport")
    assert modes[i + 1] == "starting" and sup.events[i + 1].reason.startswith("faded")
    gains = np.array([g for _, g in jumped])
    assert gains.min() == 0.0
    assert sup.take_reset() is True and sup.take_reset() is False


def test_estop_parks_then_stops() -> None:
    sup = Supervisor()
    drive(sup, 0.0, 4.0)
    sup.estop(4.0, "SIGINT")
    state = packet(4.0, 99_999)
    gains = [sup.update(4.0 + k * DT, state) for k in range(2500)]
    assert sup.stopped and gains[-1] == 0.0
    assert [e.mode for e in sup.events][-2:] == ["parking", "stopped"]
    assert sup.events[-2].reason == "SIGINT"


def script_ticks(script: list[tuple[str, float]]
                 ) -> Iterator[tuple[str, float, VehicleState | None]]:
    """("estop", t, None) and ("tick", t, state) of a script of (action, seconds) at
    1 kHz: 60 Hz packets driving at 20 m/s, none in a "gap", flagged paused in a
    "pause", 1 km apart in a "jump", the heading turned 2 rad a packet in a "spin"; an
    "estop" asks for the e-stop at its start."""
    t, seq, x, yaw = 0.0, 0, 0.0, 0.0
    state = None
    for action, seconds in script:
        if action == "estop":
            yield "estop", t, None
        for _ in range(int(seconds / DT)):
            t += DT
            if action != "gap" and int(t * 60) != int((t - DT) * 60):
                seq += 1
                x += 20.0 / 60
                x += 1000.0 if action == "jump" else 0.0
                yaw += 2.0 if action == "spin" else 0.0
                state = VehicleState(
                    t_recv=t, seq=seq, specific_force=np.array([0.0, 0.0, 9.81]),
                    angular_velocity=np.zeros(3), position=np.array([x, 0.0, 0.0]),
                    velocity=np.array([20.0, 0.0, 0.0]), rpy=np.array([0.0, 0.0, yaw]),
                    extra={"paused": action == "pause"})
            yield "tick", t, state


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.sampled_from(["live", "gap", "pause", "jump", "estop"]),
                          st.floats(0.01, 1.5)), min_size=1, max_size=8))
def test_gain_stays_in_unit_interval_and_continuous(script) -> None:
    sup = Supervisor()
    prev = 0.0
    for kind, t, state in script_ticks(script):
        if kind == "estop":
            sup.estop(t)
            continue
        g = sup.update(t, state)
        assert 0.0 <= g <= 1.0
        # the steepest ramp is the teleport fade (1 s): slope <= 1.875 per second
        assert abs(g - prev) <= 1.875 * DT / 1.0 + 1e-9
        prev = g
    assert all(e.previous != e.mode or e.reason for e in sup.events)


def test_teleport_kernel_takes_any_vector_type() -> None:
    """The jump test is one compiled call; lists, read-only or strided arrays give the
    same answer as float64 arrays (converted first, never a recompile in a tick)."""
    cfg = SupervisorConfig()
    for position, jumped in (((0.0, 0.0, 0.0), False), ((50.0, 0.0, 0.0), True)):
        for kind in ("array", "list", "readonly", "strided"):
            sup = Supervisor(cfg)
            prev, new = packet(1.0, 1), packet(1.001, 2, position=position, speed=0.0)
            if kind == "list":
                new = VehicleState(**{**{f: getattr(new, f) for f in new.__slots__},
                                      "position": list(position)})
            elif kind == "readonly":
                p = np.array(position, dtype=float)
                p.flags.writeable = False
                new = VehicleState(**{**{f: getattr(new, f) for f in new.__slots__},
                                      "position": p})
            elif kind == "strided":
                new = VehicleState(**{**{f: getattr(new, f) for f in new.__slots__},
                                      "position": np.repeat(position, 2)[::2]})
            sup._last_state = prev
            assert sup._teleported(new) is jumped, (kind, position)
    # orientation: a 61 degree yaw change between two packets is a jump, wrapped
    sup = Supervisor(cfg)
    a = VehicleState(t_recv=1.0, specific_force=np.zeros(3), angular_velocity=np.zeros(3),
                     rpy=np.array([0.0, 0.0, 3.1]))
    b = VehicleState(t_recv=1.001, specific_force=np.zeros(3), angular_velocity=np.zeros(3),
                     rpy=np.array([0.0, 0.0, -3.1]))  # 0.08 rad across +-pi: no jump
    sup._last_state = a
    assert not sup._teleported(b)
    c = VehicleState(t_recv=1.001, specific_force=np.zeros(3), angular_velocity=np.zeros(3),
                     rpy=np.array([0.0, 0.0, 3.1 - np.radians(61.0)]))
    assert sup._teleported(c)


def test_ramp_settled_value_is_the_formula_bit_for_bit() -> None:
    """A finished ramp returns its cached end value: the very float the smootherstep formula
    gives there (any start and end, also just past the end, far past it, and for a zero or
    negative duration)."""
    from bridge.supervisor import _Ramp

    rng = np.random.default_rng(11)
    for _ in range(2000):
        t0 = float(rng.uniform(-10.0, 1e4))
        duration = float(rng.choice([0.0, -1.0, rng.uniform(1e-6, 5.0)]))
        start, end = (float(x) for x in rng.uniform(-0.5, 1.5, 2))
        ramp = _Ramp(t0, duration, start, end)
        for t in (t0 + duration, np.nextafter(t0 + duration, np.inf), t0 + 2 * duration,
                  t0 + duration + 1e6, t0 - 1.0, t0 + 0.5 * duration):
            if duration <= 0.0:
                want = end
            else:
                want = min(max(start + (end - start) * smootherstep((t - t0) / duration),
                               0.0), 1.0)
            assert ramp.value(t) == want, (ramp, t)


def test_held_state_ticks_keep_the_gain_and_the_timeout() -> None:
    """Ticks that see the same state object again (the loop holds the last state) are not
    new packets: the gain stays 1 in RUNNING, and the signal still times out on time; a new
    object with the same (t_recv, seq) is not new either."""
    cfg = SupervisorConfig()
    sup = Supervisor(cfg)
    drive(sup, 0.0, 4.0)
    assert sup.mode is Mode.RUNNING
    last = packet(4.0, 1000, position=(80.0, 0.0, 0.0))
    assert sup.update(4.0, last) == 1.0
    for k in range(1, 500):
        assert sup.update(4.0 + k * DT, last) == 1.0
    twin = VehicleState(**{f: getattr(last, f) for f in last.__slots__})
    assert sup.update(4.0 + 0.5, twin) == 1.0 and sup.mode is Mode.RUNNING
    sup.update(4.0 + 0.5 + DT, last)
    assert sup.mode is Mode.SIGNAL_LOST  # 0.5 s after the last valid packet's t_recv
    assert [e.mode for e in sup.events][-1] == "signal-lost"


_ACTIONS = st.sampled_from(["live", "gap", "pause", "jump", "spin", "estop"])


@settings(max_examples=80, deadline=None)
@given(st.lists(st.tuples(_ACTIONS, st.floats(0.01, 1.5)), min_size=1, max_size=10),
       st.sampled_from([SupervisorConfig(),
                        SupervisorConfig(soft_start_s=0.05, pause_fade_s=0.02,
                                         teleport_fade_s=0.03, park_s=0.05),
                        SupervisorConfig(teleport_fade_s=0.0, pause_fade_s=0.0)]))
def test_begin_then_settle_is_update(script, cfg: SupervisorConfig) -> None:
    """The loop's split (begin before the send, take_reset, settle after it) gives every
    tick the gain, cueing reset, mode and events of one update(): over soft starts,
    pauses, position and orientation jumps, signal losses and e-stops, with the default
    ramps, very short ones, and zero-length fades (which begin() does not defer)."""
    whole, split = Supervisor(cfg), Supervisor(cfg)
    deferred = 0
    for kind, t, state in script_ticks(script):
        if kind == "estop":
            whole.estop(t)
            split.estop(t)
            continue
        gain = whole.update(t, state)
        reset = whole.take_reset()
        split_gain = split.begin(t, state)
        deferred += split._unsettled is not None
        split_reset = split.take_reset()
        split.settle()
        assert split_gain == gain and split_reset == reset, t
        assert split.mode is whole.mode
    assert split.events == whole.events
    if cfg.teleport_fade_s == 0.0:
        assert deferred == 0  # a zero-length fade: begin() does it all


def test_settle_is_kept_in_order_when_a_tick_is_left_unsettled() -> None:
    """A tick whose settle() never ran (its send raised) is settled by the next begin()
    or estop() first: a jump seen then still fades out, at the jump's own tick time."""
    sup = Supervisor()
    drive(sup, 0.0, 4.0)
    assert sup.mode is Mode.RUNNING
    sup.begin(4.0, packet(4.0, 10_000, position=(5000.0, 0.0, 0.0)))
    assert sup.mode is Mode.RUNNING  # the jump's test is left to settle()
    sup.begin(4.001, packet(4.001, 10_001, position=(5000.3, 0.0, 0.0)))
    assert sup.mode is Mode.TELEPORT and sup.events[-1].t == 4.0
    sup.settle()
    sup.begin(4.002, packet(4.002, 10_002, position=(9000.0, 0.0, 0.0)))
    sup.estop(4.003)
    assert [e.mode for e in sup.events][-2:] == ["teleport", "parking"]
