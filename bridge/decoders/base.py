"""The contract every game-telemetry decoder keeps (one module per protocol beside this one).

A decoder turns one datagram into a :class:`~washout.messages.VehicleState` in the
vehicle frame of DESIGN.md (ISO 8855: x forward, y left, z up, body-fixed; SI units),
saying in its module docstring how it converts the game's axes and units, with the
game's documentation as source. Decoders may keep state (the previous sample) to derive
what the game does not send (angular velocity from successive orientations, specific
force from velocity differences); derived quantities are listed in
``VehicleState.extra["derived"]``.

Outcomes of :meth:`Decoder.decode`:

* a ``VehicleState``: a packet that moves the vehicle;
* ``None``: a valid packet of the protocol that carries no motion for us (another packet
  id, another car, the menu); the caller counts it as ignored;
* :class:`DecodeError`: a malformed packet (wrong size, bad magic, non-finite values
  where the protocol forbids them...); the caller counts and drops it, the loop goes on.

A decoder may also have ``prepare_next()``: the loop calls it after each tick's send, to
make the arrays of the next packet's state there instead of in the decode (the native
decoder's output block: ~3-4 us less between a packet and its setpoint).

A paused game or a menu is reported as a state with ``extra["paused"] = True`` where the
protocol says so (Forza IsRaceOn = 0), so the supervisor can wash out to neutral.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

from washout.messages import VehicleState


class DecodeError(ValueError):
    """A datagram that is not a valid packet of the protocol; the message says why."""


@runtime_checkable
class Decoder(Protocol):
    """One game protocol."""

    name: str
    """Short protocol name, as on the command line (``forza``, ``f1``, ``dirt``...)."""

    def matches(self, datagram: bytes) -> bool:
        """True when the datagram looks like this protocol (size, magic, header)."""
        ...

    def decode(self, datagram: bytes, t_recv: float) -> VehicleState | None:
        """Decode one datagram received at monotonic time ``t_recv`` (s)."""
        ...

    def reset(self) -> None:
        """Forget the previous sample (a new session, or after a teleport)."""
        ...
