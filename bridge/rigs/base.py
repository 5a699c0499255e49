"""Rig drivers: where the setpoints go, and what the rig reports back.

One interface for every rig (``none``, ``zmq+pub://`` for a real motion controller, and
the pybullet plant of the replay issue): :meth:`RigDriver.send` takes the tick's
:class:`~cdpr.setpoint.CableSetpoint` without blocking; :meth:`RigDriver.feedback`
returns the newest :class:`RigState` the rig reported, or None.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from cdpr.setpoint import CableSetpoint

FloatArray = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class RigState:
    """What the rig measured (DESIGN.md field names): encoder lengths (m), load-cell or
    simulated tensions (N), and the platform pose (m, rad; estimated by forward kinematics
    or given by the plant). ``true_position``/``true_rpy``: the plant's ground truth (m,
    rad; None for a real rig)."""

    t: float
    lengths: FloatArray
    tensions: FloatArray
    position: FloatArray
    rpy: FloatArray
    true_position: FloatArray | None = None
    true_rpy: FloatArray | None = None


class RigDriver(Protocol):
    """A rig the loop drives."""

    url: str

    def send(self, setpoint: CableSetpoint) -> None:
        """Hand over one setpoint; never blocks the loop."""
        ...

    def feedback(self) -> RigState | None:
        """The newest RigState reported since the last call, or None."""
        ...

    def close(self) -> None:
        """Release sockets and files."""
        ...
