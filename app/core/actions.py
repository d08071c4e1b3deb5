"""Every action on a bike as a frozen schema model with its bounds: one definition.

The HTTP API takes these as request bodies (a bad value is a 422 naming the field and
its bounds), the CLI and the panel take their ranges from them, and a ``Session`` hands
them to its runner as its commands. ``checked`` builds one from loose values, or raises
``ActionError`` (a ValueError) in one line and nothing happens.
"""

from __future__ import annotations

from typing import Any, TypeVar

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from app.core.params import LabParams
from control.calibration import Calibration


class ActionError(ValueError):
    """An action's input is out of its bounds, or not a finite number; nothing was done."""


class Action(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=True)


class Push(Action):
    """A shove at the axle (or at ``height_m`` up the frame)."""

    impulse_ns: float = Field(..., ge=-1.0, le=1.0,
                              description="Impulse in N·s; positive pushes the top to the left.")
    height_m: float | None = Field(None, ge=0.0, le=0.5,
                                   description="Where it lands on the frame (default: the axle).")


class Reset(Action):
    """Stand the bike up at a lean and reboot its brain (the gyro is recalibrated)."""

    lean_deg: float = Field(0.0, ge=-45.0, le=45.0, description="Lean to stand the bike at.")


class Step(Action):
    """While paused, run exactly this many control periods."""

    periods: int = Field(1, ge=1, le=1000, description="Control periods to advance.")


class Speed(Action):
    """Slow motion."""

    speed: float = Field(..., ge=0.1, le=1.0, description="1 is real time, 0.1 is slow motion.")


class Calibrate(Action):
    """Run the six-position and still-gyro procedure on a fresh board."""

    samples_per_position: int = Field(200, ge=1, le=20000,
                                      description="Readings averaged in each position.")
    seed: int = Field(0, ge=0, le=2**31 - 1, description="The board's noise seed.")


class Pause(Action):
    """Freeze simulated time."""


class Resume(Action):
    """Let simulated time run again."""


class SetParams(Action):
    """Install a whole, validated parameter set."""

    model_config = ConfigDict(arbitrary_types_allowed=True)
    params: LabParams


class SetCalibration(Action):
    """Give the brain new calibration values (as writing them to EEPROM would)."""

    model_config = ConfigDict(arbitrary_types_allowed=True)
    calibration: Calibration


def bounds(model: type[Action], name: str) -> tuple[float, float]:
    """The (lo, hi) of one field, for a slider or a command-line check."""
    lo = hi = None
    for m in model.model_fields[name].metadata:
        lo = getattr(m, "ge", lo)
        hi = getattr(m, "le", hi)
    if lo is None or hi is None:
        raise KeyError(f"{model.__name__}.{name} has no bounds")
    return float(lo), float(hi)


_A = TypeVar("_A", bound="Action")


def checked(model: type[_A], **values: Any) -> _A:
    """``model(**values)``, or ActionError in one line naming the field and its bounds."""
    try:
        return model(**values)
    except ValidationError as exc:
        err = exc.errors()[0]
        name = ".".join(str(p) for p in err["loc"])
        where = ""
        if name in model.model_fields:
            try:
                lo, hi = bounds(model, name)
                where = f" (from {lo:g} to {hi:g})"
            except KeyError:
                pass
        raise ActionError(f"{name}: {err['msg']}{where}") from None
