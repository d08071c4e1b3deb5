"""Tilt cutoff with hysteresis, as balancing firmwares do it.

The motor is cut when the estimated lean passes ``cutoff``. It is re-armed only after the
lean has stayed within ``rearm`` for ``hold_s``, so a bike on its side does not thrash the
wheel, and a bike lifted upright by hand comes back to life.
"""

from __future__ import annotations

import math

REARM_RULE = "safety.rearm_deg must be below safety.tilt_cutoff_deg"


def rearm_within_cutoff(rearm_deg: float, cutoff_deg: float) -> bool:
    """The one rule that crosses the safety's fields: re-arm strictly inside the cut-off
    (the schema, the simulated firmware and this brain all ask it here)."""
    return rearm_deg < cutoff_deg


class TiltCutoff:
    """``update(lean_rad, dt) -> armed``."""

    def __init__(self, cutoff_deg: float, rearm_deg: float, hold_s: float) -> None:
        if not rearm_within_cutoff(rearm_deg, cutoff_deg):
            raise ValueError(REARM_RULE)
        self.cutoff_rad = math.radians(cutoff_deg)
        self.rearm_rad = math.radians(rearm_deg)
        self.hold_s = hold_s
        self.armed = True
        self._held_s = 0.0

    def update(self, lean_rad: float, dt: float) -> bool:
        lean = abs(lean_rad)
        if self.armed:
            if lean > self.cutoff_rad:
                self.armed = False
                self._held_s = 0.0
        elif lean < self.rearm_rad:
            self._held_s += dt
            if self._held_s >= self.hold_s:
                self.armed = True
        else:
            self._held_s = 0.0
        return self.armed
