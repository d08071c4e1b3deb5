"""The design document's IMU calibration, and its application to raw counts.

Accelerometer (six positions)
    Hold each axis straight up, then straight down, and average the reading along that
    axis. Then, per axis:

        Sensitivity = (max − min) / 2        Bias = (max + min) / 2
        Acceleration = (Sensor − Bias) / Sensitivity        (in g)

Gyroscope (held still)
    Average each axis while the board is still: that is the bias. ω = Sensor − Bias, then
    times 8.75 mdps per digit.

One conversion for one bike and for many
    ``Calibration.accel_g``, ``gyro_rad_s`` and ``gyro_x_rad_s`` are plain arithmetic, so
    they work on numbers (the scalar brain, control/brain.py) and on numpy arrays alike
    (the batch brain, control/batch.py): ``Calibration.stack`` puts N bikes' calibrations
    into one whose fields are arrays of shape (N,), and the readings are then arrays of
    shape (N,) too. The arithmetic is the same expression in both, so a bike's values are
    the same to the last bit in either brain.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import cast, overload

import numpy as np

from control.hw import ASSUMED_ACCEL_LSB_PER_G, ASSUMED_GYRO_DPS_PER_LSB

AXES = ("x", "y", "z")
POSITIONS = ("x_up", "x_down", "y_up", "y_down", "z_up", "z_down")
_GYRO_RAD_PER_LSB = math.radians(ASSUMED_GYRO_DPS_PER_LSB)


@dataclass(frozen=True)
class Calibration:
    """Per-axis accelerometer sensitivity (counts/g) and bias (counts), gyro bias (counts)."""

    accel_sensitivity: tuple[float, float, float] = (ASSUMED_ACCEL_LSB_PER_G,) * 3
    accel_bias: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gyro_bias: tuple[float, float, float] = (0.0, 0.0, 0.0)
    source: str = field(default="nominal", compare=False)

    @overload
    def accel_g(self, raw: Sequence[int]) -> tuple[float, float, float]: ...
    @overload
    def accel_g(self, raw: Sequence[np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray]: ...

    def accel_g(self, raw: Sequence[int] | Sequence[np.ndarray]
                ) -> tuple[float, float, float] | tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Acceleration in g from raw counts: (Sensor − Bias)/Sensitivity per axis."""
        s, b = self.accel_sensitivity, self.accel_bias
        return ((raw[0] - b[0]) / s[0], (raw[1] - b[1]) / s[1], (raw[2] - b[2]) / s[2])

    def gyro_rad_s(self, raw: Sequence[int]) -> tuple[float, float, float]:
        """Angular rate in rad/s from raw counts: (Sensor − Bias) × 8.75 mdps."""
        b = self.gyro_bias
        k = _GYRO_RAD_PER_LSB
        return ((raw[0] - b[0]) * k, (raw[1] - b[1]) * k, (raw[2] - b[2]) * k)

    @overload
    def gyro_x_rad_s(self, raw_x: float) -> float: ...
    @overload
    def gyro_x_rad_s(self, raw_x: np.ndarray) -> np.ndarray: ...

    def gyro_x_rad_s(self, raw_x: float | np.ndarray) -> float | np.ndarray:
        """The roll rate alone (rad/s) from the gyro's x counts: ``gyro_rad_s``'s first axis."""
        return (raw_x - self.gyro_bias[0]) * _GYRO_RAD_PER_LSB

    @classmethod
    def stack(cls, calibrations: Sequence[Calibration]) -> Calibration:
        """N bikes' calibrations as one, each axis an array of shape (N,) (for arrays of
        readings; such a calibration is not compared with ``==``)."""
        if not calibrations:
            raise ValueError("need at least one calibration")

        def col(get: Callable[[Calibration], tuple[float, float, float]]
                ) -> tuple[float, float, float]:
            # Arrays of shape (N,) where one bike's floats stand: the fields' annotation
            # names the scalar case, and the arithmetic is the same (module docstring).
            return cast(tuple[float, float, float],
                        tuple(np.array([get(c)[k] for c in calibrations], dtype=float)
                              for k in range(3)))

        sources = {c.source for c in calibrations}
        return cls(col(lambda c: c.accel_sensitivity), col(lambda c: c.accel_bias),
                   col(lambda c: c.gyro_bias), source=sources.pop() if len(sources) == 1 else "mixed")


def mean3(samples: Iterable[Sequence[float]]) -> tuple[float, float, float]:
    """Per-axis average of a run of three-axis readings."""
    sx = sy = sz = 0.0
    n = 0
    for s in samples:
        sx += s[0]
        sy += s[1]
        sz += s[2]
        n += 1
    if n == 0:
        raise ValueError("no samples to average")
    return (sx / n, sy / n, sz / n)


def accel_six_position(
    readings: Mapping[str, Sequence[float]],
) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """Sensitivity and bias per axis from the six held positions.

    ``readings[pos]`` is the averaged (x, y, z) raw reading with the board held in ``pos``
    (``"z_up"`` means the z axis points at the sky, so it reads +1 g).
    """
    missing = [p for p in POSITIONS if p not in readings]
    if missing:
        raise ValueError(f"missing positions: {', '.join(missing)}")
    sens, bias = [], []
    for k, axis in enumerate(AXES):
        hi = readings[f"{axis}_up"][k]
        lo = readings[f"{axis}_down"][k]
        if hi <= lo:
            raise ValueError(f"{axis} axis: 'up' reading {hi} is not above 'down' {lo}")
        sens.append((hi - lo) / 2.0)
        bias.append((hi + lo) / 2.0)
    return (sens[0], sens[1], sens[2]), (bias[0], bias[1], bias[2])


def gyro_still(samples: Iterable[Sequence[int]]) -> tuple[float, float, float]:
    """Gyro bias: the average reading while held still."""
    return mean3(samples)
