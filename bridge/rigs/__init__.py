"""Rig drivers behind one interface (:mod:`bridge.rigs.base`): ``none``, ``pybullet``,
``zmq+pub://``."""

from __future__ import annotations

from typing import TYPE_CHECKING

from bridge.rigs.base import RigDriver, RigState

if TYPE_CHECKING:
    from cdpr.robot import Robot

RIG_URLS = "none, pybullet, pybullet+gui or zmq+pub://HOST:PORT"
PHYSICS_DT_S = 1e-3
"""The plant's longest physics step, s (sub-steps for slower loops)."""


def open_rig(url: str, feedback_url: str | None = None, robot: Robot | None = None,
             dt: float | None = None, drive: str | None = None, *,
             curve: str | None = None, insecure: bool = False) -> RigDriver:
    """The rig driver of a ``--rig`` URL.

    Parameters
    ----------
    url : str
        ``none`` (setpoints go nowhere), ``pybullet`` (the simulated plant,
        :class:`replays.plant.PybulletRig`, DIRECT mode), ``pybullet+gui`` (the same with
        pybullet's window) or ``zmq+pub://HOST:PORT`` (a real motion controller).
    feedback_url : str, optional
        ``zmq+pub`` only: where the rig publishes its RigState.
    robot : Robot, optional
        The robot the plant simulates (required by ``pybullet``).
    dt : float, optional
        ``pybullet`` only: the plant's step per setpoint, s (the loop period; default the
        plant's own, 1 ms), in sub-steps of at most :data:`PHYSICS_DT_S`; with it the
        plant also follows the setpoints' clock (``follow_clock``: a late tick advances
        it by the time it stands for), as a live loop needs.
    drive : str, optional
        ``pybullet`` only: the winch drive model (:data:`replays.winch.DRIVES`; default
        the plant's, ``servo``).

    curve : str, optional
        ``zmq+pub`` only: a ``cablesim keys`` folder (CURVE, :mod:`bridge.rigs.curve`).
    insecure : bool
        ``zmq+pub`` only: allow a plain link on a non-loopback address.

    Raises
    ------
    ValueError
        Unknown URL, ``pybullet`` without a robot, ``--curve`` on another rig, a plain
        link on a network address without ``insecure``.
    """
    if curve and not url.startswith("zmq+pub://"):
        raise ValueError(f"--curve applies to --rig zmq+pub://HOST:PORT, not {url!r}")
    if url == "none":
        from bridge.rigs.none import NullRig

        return NullRig()
    if url in ("pybullet", "pybullet+gui"):
        if robot is None:
            raise ValueError(f"--rig {url}: the plant needs the robot (open_rig(..., robot=))")
        import math

        from replays.plant import PybulletRig

        options: dict[str, float | int | bool | str] = {"gui": url == "pybullet+gui"}
        if drive is not None:
            options["drive"] = drive
        if dt is not None:
            options["dt"] = float(dt)
            # physics at 1 ms or finer whatever the loop rate (the stiff cables make a
            # coarser explicit step unstable: at 200 Hz without sub-steps tensions swing
            # 0-1200 N)
            options["substeps"] = max(1, math.ceil(float(dt) / PHYSICS_DT_S - 1e-9))
            options["follow_clock"] = True  # a late live tick stands for more time
        return PybulletRig(robot, **options)
    if url.startswith("zmq+pub://"):
        from bridge.rigs.zmq_pub import ZmqPubRig

        return ZmqPubRig(url, feedback_url, curve=curve, insecure=insecure)
    raise ValueError(f"unknown rig {url!r}: use {RIG_URLS}")


__all__ = ["RIG_URLS", "RigDriver", "RigState", "open_rig"]
