"""DiRT Rally 1 / 2.0 legacy UDP (``extradata=3``) -> :class:`VehicleState`.

Two interfaces over one conversion: the batch functions (:func:`load_capture`,
:func:`states_from_samples`, :func:`load_states`, :func:`decode_datagrams`; central or
backward differences over a whole capture, used by the cueing evaluation) and the
streaming :class:`DirtDecoder` (name ``dirt``, the bridge's live decoder: causal, one
datagram at a time, the same numbers as ``states_from_samples(..., causal=True,
span=STREAM_SPAN)`` from the ``span``-th datagram on; before that it differences over the
datagrams it has, and the very first one gets zero derivatives). Moved here from
``washout/dirt.py`` (washout does not import the bridge). The datagram is 66 little-endian
float32 (264 bytes), fields in the order of :data:`FIELDS` (byte offset = 4 x index):
world position at bytes 16-24 (fields 4-6), speed 28 (7), world velocity 32-40 (8-10),
roll vector 44-52 (11-13), pitch vector 56-64 (14-16), g_lat 136 (34), g_lon 140 (35).
Source of the layout: the community reverse-engineered Codemasters table used by
github ErlerPhilipp/dr2_logger (``source/dr2/udp_data.py``) and soong-construction
/dirt-rally-time-recorder; the game ships no official document. RPM fields are sent
divided by 10.

The game's axes, determined from the capture ``dr2_noorinbee_descent.npz`` (Renault 5
Turbo, Noorinbee Ridge Descent; ``tools/cueing_report.py`` and ``tests/test_evaluate.py``
recheck them):

* World frame: **y is up**, x and z horizontal. Airborne moments show a plateau of the
  world acceleration dv/dt at y = -9.8 m/s^2 and none at +9.8; the roll and pitch vectors
  are horizontal on average and their cross product is +y.
* ``pitch vector`` = the car's **forward** unit axis in world coordinates (velocity . pitch
  vector = 0.98 on average above 5 m/s; throttle correlates +0.72 with the acceleration
  along it, brake -0.71).
* ``roll vector`` = the car's **right** unit axis: accelerating towards it loads the left
  suspension (correlation 0.94; the suspension reads larger when compressed, as the front
  does under braking), the front-left wheel turns faster (88 % of the coasting samples),
  and at low slip angle (< 2 deg) steering > 0 (right, as in the Codemasters F1 spec)
  goes with it (99.5 %).
* Hence right x forward = up holds with the numbers as sent: the world triad (x, y, z) is
  **right-handed** (with x, y, z read as given), and the ISO 8855 body axes in world
  coordinates are ``x = pitch``, ``y = -roll``, ``z = roll x pitch``.
* ``g_lat``, ``g_lon`` are the horizontal *kinematic* acceleration in g, gravity not
  included: g_lon = (dv/dt . forward) / g (regression slope 0.99), g_lat = (dv/dt . left) / g
  (slope 0.97), i.e. positive to the car's left.
* Clock: ``lap_time`` advances by exactly 1/60 s per datagram (the physics step of the
  states sent) while ``run_time`` is the send clock with +-8 ms jitter; position
  differences over ``lap_time`` match ``speed`` to 0.08 % (median) but over ``run_time``
  only to 14 %. The derivatives below use the ``lap_time`` step where it advances
  (0 < step < 0.1 s), else the ``run_time`` step.

Conversion into the vehicle frame (ISO 8855, x forward, y left, z up):

* R = [p, -r, r x p] (columns, game world <- body), Gram-Schmidt orthonormalised.
* Angular velocity (**derived**): w_k = log(R_{k-h}^T R_{k+h}) / (t_{k+h} - t_{k-h}) in body
  axes (central difference over h = ``span`` steps; clipped at the ends; backward,
  (k - h, k), with ``causal=True``).
* Specific force (**derived**): f_k = R_k^T (dv/dt - g_w), g_w = (0, -9.81, 0) in game world
  coordinates, dv/dt from the same differences of the world velocity.
* ``velocity`` = R^T v (body); ``position`` = (z, x, y) of the game (a right-handed z-up
  world: x_w = game z, y_w = game x, z_w = game y); ``rpy`` of that world <- body rotation.
``extra["derived"]`` names which fields are derived and how.
"""

from __future__ import annotations

import math
import struct
from collections import deque
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

from bridge.decoders.base import DecodeError
from cdpr.fastinit import slot_filler
from cdpr.rotation import rpy_from_matrix
from washout.messages import GRAVITY, VehicleState

FloatArray = NDArray[np.float64]

SOURCE = "dirt"
N_FIELDS = 66
PACKET_SIZE = 4 * N_FIELDS
PHYSICS_DT = 1.0 / 60.0
"""The ``lap_time`` step between datagrams in the capture, s."""

FIELDS: tuple[str, ...] = (
    "run_time", "lap_time", "distance", "progress", "pos_x", "pos_y", "pos_z", "speed",
    "vel_x", "vel_y", "vel_z", "roll_x", "roll_y", "roll_z", "pitch_x", "pitch_y", "pitch_z",
    "susp_rl", "susp_rr", "susp_fl", "susp_fr", "susp_vel_rl", "susp_vel_rr", "susp_vel_fl",
    "susp_vel_fr", "wsp_rl", "wsp_rr", "wsp_fl", "wsp_fr", "throttle", "steering", "brake",
    "clutch", "gear", "g_lat", "g_lon", "current_lap", "rpm", "sli_pro_support", "car_pos",
    "kers_level", "kers_max_level", "drs", "traction_control", "anti_lock_brakes",
    "fuel_in_tank", "fuel_capacity", "in_pit", "sector", "sector_1_time", "sector_2_time",
    "brake_temp_rl", "brake_temp_rr", "brake_temp_fl", "brake_temp_fr", "tyre_pressure_rl",
    "tyre_pressure_rr", "tyre_pressure_fl", "tyre_pressure_fr", "laps_completed",
    "total_laps", "track_length", "last_lap_time", "max_rpm", "idle_rpm", "max_gears",
)
"""Field names in wire order (byte offset = 4 x index)."""

INDEX = {name: i for i, name in enumerate(FIELDS)}

_STRUCT = struct.Struct(f"<{N_FIELDS}f")
"""The wire layout, precompiled."""

GAME_TO_WORLD = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
"""Maps game world coordinates (x, y up, z) to the z-up world (x_w, y_w, z_w) = (z, x, y)."""

GRAVITY_GAME = np.array([0.0, -GRAVITY, 0.0])
"""Gravity in game world coordinates (y up), m/s^2."""

DEFAULT_SPAN = 2
"""Steps either side of the derivative differences. With 1 (one 1/60 s step) the
suspension bottoming out on landings reads up to 107 m/s^2 in the capture; 2 (a 1/15 s
central difference, first null at 15 Hz, gain 0.94 at 3 Hz and 0.41 at 10 Hz) keeps the
rigid-body band a cueing can use: the capture then peaks at 72 m/s^2 (hard landings: 9 of
12151 samples above 60) and 99.9 % of the samples stay below 50 m/s^2."""

STREAM_SPAN = 4
"""Steps of :class:`DirtDecoder`'s backward differences: 4 x 1/60 s = 1/15 s, the window of
the central :data:`DEFAULT_SPAN` difference, 1/30 s later. A shorter causal window lets the
landings through: over the capture the backward difference peaks at 107 m/s^2 with span 2,
83 with 3 and 72 with 4 (9 samples above 60 in every case)."""

_EXTRA_FIELDS = ("speed", "gear", "throttle", "brake", "steering", "clutch", "g_lat", "g_lon",
                 "lap_time", "distance", "progress")


def unpack(datagram: bytes) -> FloatArray:
    """The 66 fields of one ``extradata=3`` datagram as float64 (wire order).

    Raises
    ------
    ValueError
        If the datagram is shorter than 264 bytes.
    """
    if len(datagram) < PACKET_SIZE:
        raise ValueError(f"DiRT extradata=3 datagram needs {PACKET_SIZE} bytes, "
                         f"got {len(datagram)}")
    return np.array(_STRUCT.unpack_from(datagram), dtype=float)


def load_capture(path: str | Path) -> FloatArray:
    """``samples`` (66, N) of a dr2_logger ``.npz`` capture, one column per datagram."""
    with np.load(path) as data:
        samples = np.asarray(data["samples"], dtype=float)
    if samples.ndim != 2 or samples.shape[0] != N_FIELDS:
        raise ValueError(f"{path}: expected samples of shape (66, N), got {samples.shape}")
    return samples


def body_rotation(roll_vector: ArrayLike, pitch_vector: ArrayLike) -> FloatArray:
    """Rotation game world <- ISO 8855 body, R = [p, -r, r x p], orthonormalised.

    Parameters
    ----------
    roll_vector, pitch_vector : array_like, shape (..., 3)
        The car's right and forward unit axes in game world coordinates.

    Returns
    -------
    ndarray, shape (..., 3, 3)
        Columns: body x (forward), y (left), z (up) in game world coordinates.
    """
    fwd = np.asarray(pitch_vector, dtype=float)
    right = np.asarray(roll_vector, dtype=float)
    fwd = fwd / np.linalg.norm(fwd, axis=-1, keepdims=True)
    right = right - np.sum(right * fwd, axis=-1, keepdims=True) * fwd
    right = right / np.linalg.norm(right, axis=-1, keepdims=True)
    up = np.cross(right, fwd)
    return np.stack([fwd, -right, up], axis=-1)


def physics_time(samples: FloatArray) -> FloatArray:
    """A time base (s) whose steps are the physics steps: ``lap_time`` steps where they
    advance by 0 < step < 0.1 s, ``run_time`` steps elsewhere; starts at ``run_time[0]``."""
    run = samples[INDEX["run_time"]]
    lap = samples[INDEX["lap_time"]]
    if run.size < 2:
        return run.copy()
    step = np.diff(lap)
    fallback = np.diff(run)
    ok = (step > 0.0) & (step < 0.1)
    step = np.where(ok, step, np.where(fallback > 0.0, fallback, PHYSICS_DT))
    return run[0] + np.concatenate([[0.0], np.cumsum(step)])


def _differences(t: FloatArray, causal: bool, span: int
                 ) -> tuple[NDArray[np.int_], NDArray[np.int_], FloatArray]:
    """Index pairs (i0, i1) and their time step for the derivative at every sample:
    (k - span, k + span) central, (k - span, k) causal, clipped to the capture."""
    n = t.size
    k = np.arange(n)
    i0 = np.maximum(k - span, 0)
    i1 = k.copy() if causal else np.minimum(k + span, n - 1)
    i1 = np.where(i1 == i0, np.minimum(i0 + 1, n - 1), i1)
    dt = t[i1] - t[i0]
    return i0, i1, np.where(dt > 0.0, dt, PHYSICS_DT)


def states_from_samples(samples: FloatArray, causal: bool = False, span: int = DEFAULT_SPAN,
                        source: str = SOURCE) -> list[VehicleState]:
    """Decode a capture (66, N) into vehicle states (see the module docstring).

    Parameters
    ----------
    samples : ndarray, shape (66, N)
        Fields in wire order, one column per datagram.
    causal : bool
        Backward differences (what a live decoder can do, half a step late) instead of
        central differences.
    span : int
        Steps either side of the difference (>= 1); see :data:`DEFAULT_SPAN`.
    source : str
        The ``source`` of the states.

    Returns
    -------
    list of VehicleState
        ``t_game`` = ``run_time``; ``t_recv`` = the physics time base of
        :func:`physics_time` (the clock the derivatives use); ``extra`` holds speed, gear,
        pedals, g_lat, g_lon, lap_time, rpm (x 10 applied) and ``derived``.
    """
    samples = np.asarray(samples, dtype=float)
    if samples.ndim == 1:
        samples = samples[:, None]
    n = samples.shape[1]
    col = {name: samples[INDEX[name]] for name in FIELDS}
    R = body_rotation(samples[11:14].T, samples[14:17].T)  # (N, 3, 3)
    vel_w = samples[8:11].T
    t = physics_time(samples)
    if n >= 2:
        i0, i1, dt = _differences(t, causal, max(1, int(span)))
        acc_w = (vel_w[i1] - vel_w[i0]) / dt[:, None]
        rel = Rotation.from_matrix(np.einsum("nji,njk->nik", R[i0], R[i1]))
        omega = rel.as_rotvec() / dt[:, None]
    else:
        acc_w = np.zeros((n, 3))
        omega = np.zeros((n, 3))
    f_body = np.einsum("nji,nj->ni", R, acc_w - GRAVITY_GAME)
    v_body = np.einsum("nji,nj->ni", R, vel_w)
    rpy = rpy_from_matrix(np.einsum("ij,njk->nik", GAME_TO_WORLD, R))
    pos = samples[4:7].T @ GAME_TO_WORLD.T
    how = f"{'backward' if causal else 'central'} (span {max(1, int(span))})"
    derived = {"specific_force": f"world velocity {how} differences, minus gravity",
               "angular_velocity": f"orientation {how} differences (rotation log)"}
    states = []
    for k in range(n):
        extra = {name: float(col[name][k]) for name in _EXTRA_FIELDS}
        extra["rpm"] = 10.0 * float(col["rpm"][k])
        extra["derived"] = derived
        states.append(VehicleState(
            t_recv=float(t[k]), specific_force=f_body[k], angular_velocity=omega[k],
            source=source, t_game=float(col["run_time"][k]), seq=k, rpy=rpy[k],
            velocity=v_body[k], position=pos[k], extra=extra))
    return states


def decode_datagrams(datagrams: Sequence[bytes], causal: bool = True,
                     span: int = DEFAULT_SPAN) -> list[VehicleState]:
    """Decode raw datagrams in arrival order (backward differences by default)."""
    if not datagrams:
        return []
    return states_from_samples(np.stack([unpack(d) for d in datagrams], axis=1),
                               causal=causal, span=span)


def load_states(path: str | Path, causal: bool = False,
                span: int = DEFAULT_SPAN) -> list[VehicleState]:
    """:func:`load_capture` then :func:`states_from_samples`."""
    return states_from_samples(load_capture(path), causal=causal, span=span)


def encode(values: Sequence[float] | Mapping[str, float]) -> bytes:
    """One ``extradata=3`` datagram (264 bytes) from its 66 fields.

    Parameters
    ----------
    values : sequence of 66 floats (wire order) or mapping field name -> value
        A mapping may give any subset of :data:`FIELDS`; the others are sent as 0.
    """
    if isinstance(values, Mapping):
        unknown = set(values) - set(FIELDS)
        if unknown:
            raise ValueError(f"unknown DiRT fields: {sorted(unknown)}")
        row = [float(values.get(name, 0.0)) for name in FIELDS]
    else:
        row = [float(v) for v in values]
        if len(row) != N_FIELDS:
            raise ValueError(f"DiRT extradata=3 has {N_FIELDS} fields, got {len(row)}")
    return _STRUCT.pack(*row)


def _rotation_scalar(r: Sequence[float], p: Sequence[float]) -> FloatArray | None:
    """:func:`body_rotation` of one sample in scalar maths (the streaming hot path); None
    if the vectors are not unit vectors or not perpendicular (see :data:`_MIN_AXIS_NORM`)."""
    nr = math.sqrt(r[0] * r[0] + r[1] * r[1] + r[2] * r[2])
    n_p = math.sqrt(p[0] * p[0] + p[1] * p[1] + p[2] * p[2])
    if not (_MIN_AXIS_NORM < nr < _MAX_AXIS_NORM and _MIN_AXIS_NORM < n_p < _MAX_AXIS_NORM):
        return None
    fx, fy, fz = p[0] / n_p, p[1] / n_p, p[2] / n_p
    d = r[0] * fx + r[1] * fy + r[2] * fz
    rx, ry, rz = r[0] - d * fx, r[1] - d * fy, r[2] - d * fz
    n = math.sqrt(rx * rx + ry * ry + rz * rz)
    if n < 0.5 * nr:
        return None
    rx, ry, rz = rx / n, ry / n, rz / n
    ux, uy, uz = ry * fz - rz * fy, rz * fx - rx * fz, rx * fy - ry * fx  # right x fwd
    return np.array([[fx, -rx, ux], [fy, -ry, uy], [fz, -rz, uz]])


def _rotation_log(R: FloatArray) -> FloatArray:
    """Rotation vector of a rotation matrix (scipy's ``as_rotvec`` near pi)."""
    c = 0.5 * (R[0, 0] + R[1, 1] + R[2, 2] - 1.0)
    theta = math.acos(min(1.0, max(-1.0, c)))
    if theta > 3.0:
        return Rotation.from_matrix(R).as_rotvec()
    k = 0.5 + theta * theta / 12.0 if theta < 1e-4 else 0.5 * theta / math.sin(theta)
    return k * np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])


_isfinite = math.isfinite
_new_state = slot_filler(VehicleState)
"""VehicleState(...) (all ten fields, in order) without the frozen ``__init__``."""
_MIN_AXIS_NORM = 0.5
_MAX_AXIS_NORM = 1.5
"""The roll and pitch vectors are unit vectors; norms outside this band are not DiRT."""


class DirtDecoder:
    """Streaming DiRT Rally 1 / 2.0 ``extradata=3`` decoder (name ``dirt``).

    Stateful and causal: it keeps the last ``span`` samples (physics time, orientation,
    world velocity) and derives, per datagram, the angular velocity (rotation log of
    ``R_{k-span}^T R_k`` over the physics-time step) and the specific force
    (``R_k^T (dv/dt - g)`` from the world velocity difference), as described in the module
    docstring. ``t_recv`` is the receive time given; the physics time base is in
    ``extra["t_physics"]``; ``seq`` counts the datagrams decoded since :meth:`reset`.

    Parameters
    ----------
    span : int
        Steps of the backward difference (>= 1); see :data:`STREAM_SPAN`.
    """

    name = SOURCE

    def __init__(self, span: int = STREAM_SPAN) -> None:
        self.span = max(1, int(span))
        how = f"backward (span {self.span})"
        self._derived = (f"world velocity {how} differences, minus gravity",
                         f"orientation {how} differences (rotation log)")
        # the last ``span`` samples: the oldest is k - span when sample k arrives
        self._history: deque[tuple[float, FloatArray, FloatArray]] = deque(maxlen=self.span)
        self._last_run: float | None = None
        self._last_lap: float | None = None
        self._t: float | None = None
        self._count = 0

    def reset(self) -> None:
        """Forget the previous samples (a new stage, a restart)."""
        self._history.clear()
        self._last_run = self._last_lap = self._t = None
        self._count = 0

    def matches(self, datagram: bytes) -> bool:
        """True for a 264-byte datagram (the protocol has no magic or header)."""
        return len(datagram) == PACKET_SIZE

    def _physics_time(self, run: float, lap: float) -> float:
        """The next sample of :func:`physics_time`, computed causally."""
        if self._t is None or self._last_run is None or self._last_lap is None:
            return run
        step = lap - self._last_lap
        if not 0.0 < step < 0.1:
            fallback = run - self._last_run
            step = fallback if fallback > 0.0 else PHYSICS_DT
        return self._t + step

    def decode(self, datagram: bytes, t_recv: float) -> VehicleState | None:
        """Decode one datagram received at monotonic time ``t_recv`` (s).

        Returns
        -------
        VehicleState, or None for an all-zero orientation (the game's menus send zeros).

        Raises
        ------
        DecodeError
            Wrong size, non-finite fields, orientation vectors that are not unit vectors
            or are parallel, or a result that overflows.
        """
        if len(datagram) != PACKET_SIZE:
            raise DecodeError(f"DiRT extradata=3 datagram is {PACKET_SIZE} bytes, "
                              f"got {len(datagram)}")
        vals = _STRUCT.unpack(datagram)
        if not all(map(_isfinite, vals)):  # a generator: ~2.3 us, map ~1.0
            raise DecodeError("DiRT datagram has non-finite fields")
        roll_v, pitch_v = vals[11:14], vals[14:17]
        if not any(roll_v) and not any(pitch_v):
            return None
        with np.errstate(all="ignore"):
            R = _rotation_scalar(roll_v, pitch_v)
            if R is None:
                raise DecodeError("DiRT roll/pitch vectors are not perpendicular unit vectors")
            vel_w = np.array(vals[8:11])
            run, lap = vals[INDEX["run_time"]], vals[INDEX["lap_time"]]
            t = self._physics_time(run, lap)
            if self._history:
                t0, R0, v0 = self._history[0]
                dt = t - t0
                if not dt > 0.0:
                    dt = PHYSICS_DT
                acc_w = (vel_w - v0) / dt
                omega = _rotation_log(R0.T @ R) / dt
            else:
                acc_w = np.zeros(3)
                omega = np.zeros(3)
            f_body = R.T @ (acc_w - GRAVITY_GAME)
            v_body = R.T @ vel_w
            rpy = rpy_from_matrix(GAME_TO_WORLD @ R)
            pos = GAME_TO_WORLD @ np.array(vals[4:7])
        if not (math.isfinite(t) and all(map(_isfinite, (
                f_body.tolist() + omega.tolist() + v_body.tolist() + rpy.tolist()
                + pos.tolist())))):  # numpy scalars one by one: ~3.1 us, these ~0.8
            raise DecodeError("DiRT datagram decodes to non-finite values")
        self._history.append((t, R, vel_w))
        self._last_run, self._last_lap, self._t = run, lap, t
        extra: dict[str, object] = {name: float(vals[INDEX[name]]) for name in _EXTRA_FIELDS}
        extra["rpm"] = 10.0 * float(vals[INDEX["rpm"]])
        extra["t_physics"] = t
        sf_how, w_how = self._derived
        extra["derived"] = {"specific_force": sf_how, "angular_velocity": w_how}
        seq = self._count
        self._count += 1
        # VehicleState(t_recv, specific_force, angular_velocity, source, t_game, seq, rpy,
        # velocity, position, extra) with its slots filled directly (~1 us, not ~3)
        return _new_state(float(t_recv), f_body, omega, SOURCE, float(run), seq, rpy,
                          v_body, pos, extra)
