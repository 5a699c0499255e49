"""Building the per-tick messages (frozen, slotted dataclasses) without their ``__init__``.

A frozen dataclass's generated ``__init__`` sets each field through ``object.__setattr__``
(it must get past the frozen ``__setattr__``): ~2-2.5 us for the 7-9 fields of a
PlatformTarget, CableSetpoint or TensionSolution on the dev box, a tick's worth of compiled
maths. :func:`slot_filler` returns a constructor that calls the slots' descriptors
directly, one unrolled call per field (~1.2 us for PlatformTarget's 9 fields, against
~2.5 us for its ``__init__`` and ~2.3 us for a loop over the descriptors, timeit, same
run): the same frozen object afterwards, no validation, no ``__post_init__``.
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
    names = [f.name for f in fields(cls)]
    n = len(names)
    scope: dict[str, Any] = {"new": object.__new__, "cls": cls,
                             **{f"set_{i}": vars(cls)[name].__set__
                                for i, name in enumerate(names)}}
    # one unrolled function, as dataclasses writes its __init__ (no loop over the setters);
    # a wrong count of values is Python's own TypeError ("missing 2 required positional
    # arguments", "takes 7 positional arguments but 8 were given")
    args = ", ".join(f"v{i}" for i in range(n))
    body = "\n".join(f"    set_{i}(obj, v{i})" for i in range(n))
    name = f"make_{cls.__name__}"
    exec(f"def {name}({args}):\n    obj = new(cls)\n{body}\n    return obj\n", scope)
    make: Callable[..., T] = scope[name]
    make.__doc__ = f"{cls.__name__}(*values) with its slots filled directly."
    return make
