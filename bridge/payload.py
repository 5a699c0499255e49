"""Know who is in the cabin: the live loop's payload estimate during the soft start.

While the cabin waits at home (the supervisor's ``starting`` or ``signal-lost`` state with
a cue gain of at most :data:`GAIN_MAX`), :class:`PayloadMonitor` keeps the RigStates of
the rig's feedback (time, pose, load-cell tensions) whose pose is a fresh one (it differs
from the previous tick's: the plant's forward-kinematics estimate runs at 100 Hz, from the
same step's tensions; or ``every`` ticks passed), after ``settle`` ticks of feedback.
With ``window`` samples it estimates the payload (:func:`cdpr.payload.estimate_payload`,
seed 001 paper 3 Eq. (34)) with the dynamic terms of the platform's measured motion
removed (:func:`cdpr.payload.motion_from_poses`: the plant bounces at ~6.7 Hz, +-20 kg of
apparent weight, for a second after a payload other than the file's is hung on it; with
the terms removed a 300 ms window gives the mass to ~1 kg), and then:

* within the robot's ``mass_range`` and ``platform.com_range``: uses it for the rest of
  the session in the dynamics, the feasibility gate and the tension distribution
  (:meth:`cdpr.gate.Gate.set_payload` rewrites the gate's constants in place: the compiled
  tick's kernels see them with no recompilation; the setpoint generator and the washout
  get ``robot.with_payload``);
* outside: keeps the cabin parked (:meth:`bridge.supervisor.Supervisor.hold`) with one
  event, ``payload out of range: 172 kg > 150 kg``;
* a rig that sends no tensions (``--rig none``) for ``no_feedback_ticks`` ticks: the
  nominal payload is kept, and an event says so;
* ``override`` (``live --payload KG``): that mass (the file's com) is used at once.

Re-estimate: after an estimate in use, each time the cabin is parked at home again (the
gain back at most :data:`GAIN_MAX` in ``starting``, ``signal-lost`` or ``paused``, after
the cue had run) the window is taken again and the new estimate replaces the old one
(or holds the cabin parked, if out of range): a new player in a pause is weighed before
the cue resumes. A window cut short by the cue keeps the estimate in use.

Every decision is one :class:`bridge.supervisor.Event` (recorded on ``/events``), and
:meth:`summary` gives ``payload_kg``, ``payload_com_m``, ``payload_sigma_kg`` and
``payload_source`` for the session summary.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from bridge.supervisor import Event, Supervisor
from cdpr.payload import (
    PayloadEstimate,
    estimate_payload,
    measured_wrenches,
    motion_from_poses,
    payload_problem,
)
from cdpr.robot import Robot
from cdpr.rotation import matrix_from_rpy

GAIN_MAX = 0.02
"""Samples are taken while the cue's gain is at most this (the cabin at home)."""
ESTIMATING_MODES = ("starting", "signal-lost")
PARKED_MODES = ("starting", "signal-lost", "paused")
"""Where a re-estimate starts (the cabin parked at home)."""


class PayloadMonitor:
    """The loop's payload estimate and its use (module docstring).

    Parameters
    ----------
    robot : Robot, the nominal robot (its file's payload).
    targets : objects with a ``robot`` attribute to rebind (setpoint generator, washout,
        limiter) and ``gate`` (:class:`cdpr.gate.Gate`) to update in place.
    override : float, optional; ``live --payload`` (kg).
    window, every, settle : samples used, ticks between samples, samples skipped first.
    no_feedback_ticks : ticks without tensions after which the nominal payload stays.
    """

    def __init__(self, robot: Robot, targets: list[Any], gate: Any, *,
                 override: float | None = None, window: int = 30, every: int = 10,
                 settle: int = 50, no_feedback_ticks: int = 500) -> None:
        self.robot = robot
        self.targets = targets
        self.gate = gate
        self.window, self.every, self.settle = int(window), int(every), int(settle)
        self.no_feedback_ticks = int(no_feedback_ticks)
        m = robot.n_cables
        self._pos = np.zeros((window, 3))
        self._rpy = np.zeros((window, 3))
        self._tau = np.zeros((window, m))
        self._t = np.zeros(window)
        self._w = np.zeros((window, 6))
        self._last_pos: Any = None
        self._since = 0
        self._n = 0
        self._seen = 0
        self._ticks = 0
        self.done = robot.dof != 6
        self.estimate: PayloadEstimate | None = None
        self.source = "nominal"
        self.mass = robot.mass
        self.com = np.asarray(robot.com, dtype=float).copy()
        self.sigma_kg: float | None = None
        self.problem: str | None = None
        self._announce: str | None = None  # an event for the first observe()
        self._away = False  # the cue ran since the estimate in use (re-estimate armed)
        self._again = False  # this window is a re-estimate
        if override is not None:
            self._use(robot.with_payload(float(override)), "override")
            self._announce = (f"payload {self.mass:.1f} kg from --payload (not estimated), "
                              "in use")

    def summary(self) -> dict[str, Any]:
        """The session summary's payload keys (SI units)."""
        return {"payload_kg": self.mass, "payload_com_m": [float(c) for c in self.com],
                "payload_sigma_kg": self.sigma_kg, "payload_source": self.source,
                "payload_problem": self.problem}

    def status(self) -> str:
        """A few characters for the status line."""
        sigma = "" if self.sigma_kg is None else f"+-{self.sigma_kg:.1f}"
        return f"payload {self.mass:.1f}{sigma} kg ({self.source})"

    def observe(self, t: float, supervisor: Supervisor, gain: float, feedback: Any,
                target: Any) -> None:
        """One tick, after the rig's send (``feedback``: its RigState or None)."""
        if self._announce is not None:
            supervisor.events.append(Event(t, supervisor.mode.value, supervisor.mode.value,
                                           self._announce))
            self._announce = None
            self.done = True
        if self.done:
            if self.source != "estimate" or self.problem is not None:
                return
            if gain > GAIN_MAX:
                self._away = True
            elif self._away and supervisor.mode.value in PARKED_MODES:
                self._away, self._again, self.done = False, True, False
                self._n = self._seen = 0
                self._last_pos = None
            return
        self._ticks += 1
        tensions = None if feedback is None else getattr(feedback, "tensions", None)
        if tensions is None or np.size(tensions) != self.robot.n_cables:
            if self._again:
                return
            if self._seen == 0 and self._ticks >= self.no_feedback_ticks:
                self._finish(t, supervisor, "no rig feedback (tensions): nominal payload "
                             f"{self.robot.mass:.1f} kg kept", "nominal (no feedback)")
            return
        modes = PARKED_MODES if self._again else ESTIMATING_MODES
        if supervisor.mode.value not in modes or gain > GAIN_MAX:
            if self._n >= 8:
                self._estimate(t, supervisor)
            elif self._again:
                self.done = True
                self._away = gain > GAIN_MAX
            else:
                self._finish(t, supervisor, "payload not estimated (the cue started "
                             f"before the window): nominal {self.robot.mass:.1f} kg kept",
                             "nominal (no window)")
            return
        self._seen += 1
        position = feedback.position
        last, self._last_pos = self._last_pos, position
        self._since += 1
        fresh = last is None or not np.array_equal(position, last)
        if self._seen <= self.settle or not (fresh or self._since >= self.every):
            return
        self._since = 0
        k = self._n
        self._t[k] = feedback.t
        self._pos[k] = position
        self._rpy[k] = feedback.rpy
        self._tau[k] = tensions
        # A(x) tau now (~20 us after this tick's send), not all in the estimate's tick
        self._w[k] = measured_wrenches(self.robot, self._pos[k:k + 1],
                                       matrix_from_rpy(self._rpy[k])[None],
                                       self._tau[k:k + 1])[0]
        self._n = k + 1
        if self._n == self.window:
            self._estimate(t, supervisor)

    def _estimate(self, t: float, supervisor: Supervisor) -> None:
        n = self._n
        try:
            acc, omega, alpha = motion_from_poses(self._t[:n], self._pos[:n], self._rpy[:n])
            est = estimate_payload(self.robot, self._pos[1:n - 1], self._rpy[1:n - 1],
                                   self._tau[1:n - 1], acc, omega, alpha,
                                   wrenches=self._w[1:n - 1])
        except (ValueError, np.linalg.LinAlgError) as exc:
            if self._again:
                self.done = True
                supervisor.events.append(Event(
                    t, supervisor.mode.value, supervisor.mode.value,
                    f"payload not estimated again ({exc}): {self.mass:.1f} kg kept"))
                return
            self._finish(t, supervisor, f"payload not estimated ({exc}): nominal "
                         f"{self.robot.mass:.1f} kg kept", "nominal (failed)")
            return
        self.estimate = est
        self.sigma_kg = est.mass_sigma
        c, s = est.com * 100.0, est.com_sigma * 100.0
        text = (f"payload estimate {est.mass:.1f} +- {est.mass_sigma:.2f} kg, com "
                f"({c[0]:+.1f}, {c[1]:+.1f}, {c[2]:+.1f}) +- ({s[0]:.2f}, {s[1]:.2f}, "
                f"{s[2]:.2f}) cm{'' if est.z_observable else ' (z from the file)'}, "
                f"{n} samples{' (again, parked at home)' if self._again else ''}")
        problem = payload_problem(self.robot, est)
        if problem is not None:
            self.problem = problem
            self.mass, self.com = est.mass, est.com.copy()
            self.source = "estimate (refused)"
            self.done = True
            supervisor.events.append(Event(t, supervisor.mode.value, supervisor.mode.value,
                                           text))
            supervisor.hold(t, problem)
            return
        self._use(self.robot.with_payload(est.mass, est.com), "estimate")
        self.done = True
        supervisor.events.append(Event(t, supervisor.mode.value, supervisor.mode.value,
                                       text + ": in use"))

    def _finish(self, t: float, supervisor: Supervisor, reason: str, source: str) -> None:
        self.done = True
        self.source = source
        supervisor.events.append(Event(t, supervisor.mode.value, supervisor.mode.value,
                                       reason))

    def _use(self, robot: Robot, source: str) -> None:
        """The payload of ``robot`` everywhere (in place where kernels hold the arrays)."""
        self.gate.set_payload(robot)
        for obj in self.targets:
            obj.robot = robot
        self.mass = float(robot.mass)
        self.com = np.asarray(robot.com, dtype=float).copy()
        self.source = source
