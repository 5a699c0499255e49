"""Building the per-tick messages (frozen, slotted dataclasses) without their ``__init__``.

A frozen dataclass's generated ``__init__`` sets each field through ``object.__setattr__``
(it must get past the frozen ``__setattr__``): ~2-2.5 us for the 7-9 fields of a
PlatformTarget, CableSetpoint or TensionSolution on the dev box, a tick's worth of compiled
maths. :func:`slot_filler` returns a constructor that calls the slots' descriptors
directly (~1 us): the same frozen object afterwards, no validation, no ``__post_init__``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import fields, is_dataclass
from typing import Any, TypeVar

T = TypeVar("T")


def slot_filler(cls: type[T]) -> Callable[..., T]:
    """``make(*values)``, equal to ``cls(*values)`` (all fields, in declaration order), for a
    ``@dataclass(frozen=True, slots=True)`` without ``__post_init__``.

    Raises
    ------
    TypeError
        ``cls`` is not such a dataclass (checked once, here).
    """
    if not is_dataclass(cls) or "__slots__" not in vars(cls) or hasattr(cls, "__post_init__"):
        raise TypeError(f"{cls.__name__} is not a slotted dataclass without __post_init__")
    setters = tuple(vars(cls)[f.name].__set__ for f in fields(cls))
    n = len(setters)
    new = object.__new__

    def make(*values: Any) -> T:
        if len(values) != n:
            raise TypeError(f"{cls.__name__} takes {n} values, got {len(values)}")
        obj = new(cls)
        for setter, value in zip(setters, values):  # noqa: B905 - lengths checked above
            setter(obj, value)
        return obj

    make.__doc__ = f"{cls.__name__}(*values) with its slots filled directly."
    return make
