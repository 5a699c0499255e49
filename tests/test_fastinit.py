"""cdpr.fastinit.slot_filler builds the same frozen objects as the dataclasses' __init__."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from cdpr.fastinit import slot_filler
from cdpr.setpoint import CableSetpoint
from cdpr.tension import TensionSolution
from washout.messages import PlatformTarget


@pytest.mark.parametrize("cls", [PlatformTarget, CableSetpoint, TensionSolution])
def test_same_object_as_the_constructor(cls: type) -> None:
    values = [np.arange(3.0) + i if f.type in ("FloatArray", "np.ndarray") else i
              for i, f in enumerate(dataclasses.fields(cls))]
    made, built = slot_filler(cls)(*values), cls(*values)
    for f in dataclasses.fields(cls):
        assert getattr(made, f.name) is getattr(built, f.name)
    with pytest.raises(dataclasses.FrozenInstanceError):
        setattr(made, dataclasses.fields(cls)[0].name, 1.0)


def test_wrong_arity_and_wrong_class_are_refused() -> None:
    make = slot_filler(CableSetpoint)
    with pytest.raises(TypeError, match="missing 5 required positional arguments"):
        make(1.0, 2.0)
    with pytest.raises(TypeError, match="takes 7 positional arguments but 8 were given"):
        make(*range(8))

    @dataclasses.dataclass(frozen=True)
    class NoSlots:
        x: float

    with pytest.raises(TypeError, match="not a slotted dataclass"):
        slot_filler(NoSlots)
