"""The GY-80's three motion sensors and the motor's encoder, in raw register counts.

Board axes (as mounted on the frame)
    x along the roll axis, pointing to the rear; y across the frame (to the right when
    upright, seen from behind); z up the frame. The board sits at ``imu_height_m`` on the
    frame's centre line and is tilted by ``imu_offset_deg`` about x, so its angle in the
    world is ψ = θ + offset.

What each chip reads
    | chip      | reads                                           | scale        | counts            |
    |-----------|-------------------------------------------------|--------------|-------------------|
    | ADXL345   | specific force a − g of its mount point         | 256 LSB/g    | −512..511 (±2 g)  |
    | L3G4200D  | angular rate of the frame                       | 8.75 mdps/LSB| −32768..32767     |
    | HMC5883L  | Earth's field + hard-iron bias + motor's field  | 1090 LSB/Ga  | ±2047, −4096 = overflow |

    The HMC5883L's registers come in the order X, Z, Y.
    | encoder   | wheel angle relative to the frame               | counts/rev   | int32             |

    The accelerometer sees the kinematic acceleration of its mount point, not just gravity
    (docs/physics.md#imu): f_y = g·sin ψ − h·θ̈ (at zero offset), f_z = g·cos ψ − h·θ̇².

Errors
    Each axis has a bias, a scale error, white noise (density × √(ODR/2)), quantisation to
    whole counts and saturation at the chip's range. Each chip updates its registers at
    its own output data rate; between updates a read returns the last value.

Randomness
    All noise comes from the ``numpy.random.Generator`` passed in, drawn in blocks, so a
    seed reproduces every count.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np

from sim.params import G_M_S2, BikeParams, SensorParams

# The chips' nominal sensitivities, their datasheets' figures (docs/physics.md#imu). A
# simulated chip's true scale is off from them by its own scale error (the accelerometer's
# and the gyro's ``scale_error``); the brain assumes the nominal figures
# (control/hw.py, ``ASSUMED_*``). Those are two facts, with two names.
ACCEL_NOMINAL_LSB_PER_G = 256.0
GYRO_NOMINAL_DPS_PER_LSB = 0.00875
MAG_NOMINAL_LSB_PER_GAUSS = 1090.0
ACCEL_MIN, ACCEL_MAX = -512, 511
GYRO_MIN, GYRO_MAX = -32768, 32767
MAG_MIN, MAG_MAX, MAG_OVERFLOW = -2048, 2047, -4096


Vec3 = tuple[float, float, float]


@dataclass(frozen=True, slots=True)
class ChipCounts:
    """What each chip of one board really does, per axis (x, y, z), in counts.

    The one place where the sensor errors of ``SensorParams`` become register arithmetic:
    the scalar board (``Gy80``), the batch board (sim/batch.py) and the calibration bench's
    true values (app/core/experiments.py) all read it. A chip's true scale is its nominal
    one times its gain, ``1 + scale_error/100``.
    """

    accel_gain: Vec3  # true scale over nominal
    accel_bias: Vec3  # counts
    accel_noise: float  # counts: one reading's standard deviation
    gyro_gain: Vec3
    gyro_bias: Vec3  # counts (digits)
    gyro_noise: float
    mag_bias: Vec3  # counts
    mag_noise: float

    @property
    def accel_lsb_per_g(self) -> Vec3:
        """The accelerometer's true sensitivity (counts/g), what six positions measure."""
        return _scaled(ACCEL_NOMINAL_LSB_PER_G, self.accel_gain)

    @property
    def accel_counts_per_m_s2(self) -> Vec3:
        return _scaled(ACCEL_NOMINAL_LSB_PER_G / G_M_S2, self.accel_gain)

    @property
    def gyro_counts_per_rad_s(self) -> Vec3:
        return _scaled(math.degrees(1.0) / GYRO_NOMINAL_DPS_PER_LSB, self.gyro_gain)


def _scaled(nominal: float, gain: Vec3) -> Vec3:
    return (nominal * gain[0], nominal * gain[1], nominal * gain[2])


def _per_axis(f: Callable[[float], float], section: Any) -> Vec3:
    return (f(section.x), f(section.y), f(section.z))


def chip_counts(sensors: SensorParams) -> ChipCounts:
    """The chips' true scale, bias and noise in counts, from the sensor parameters."""
    a, g, m = sensors.accel, sensors.gyro, sensors.mag
    return ChipCounts(
        accel_gain=_per_axis(lambda s: 1 + s / 100, a.scale_error),
        accel_bias=_per_axis(lambda b: b / 1000 * ACCEL_NOMINAL_LSB_PER_G, a.bias),
        accel_noise=a.noise_ug_rthz * 1e-6 * math.sqrt(a.odr_hz / 2) * ACCEL_NOMINAL_LSB_PER_G,
        gyro_gain=_per_axis(lambda s: 1 + s / 100, g.scale_error),
        gyro_bias=_per_axis(lambda b: b / GYRO_NOMINAL_DPS_PER_LSB, g.bias),
        gyro_noise=g.noise_dps_rthz * math.sqrt(g.odr_hz / 2) / GYRO_NOMINAL_DPS_PER_LSB,
        mag_bias=_per_axis(lambda b: b / 1000 * MAG_NOMINAL_LSB_PER_GAUSS, m.bias),
        mag_noise=m.noise_mga / 1000 * MAG_NOMINAL_LSB_PER_GAUSS,
    )


@dataclass(frozen=True, slots=True)
class ImuSample:
    """One read of every register: the hardware interface's input side."""

    accel: tuple[int, int, int]  # ADXL345 x, y, z
    gyro: tuple[int, int, int]  # L3G4200D x, y, z
    mag: tuple[int, int, int]  # HMC5883L in register order x, z, y
    encoder_count: int


class _Noise:
    """Standard normals drawn from the generator in blocks (one call per 4096 draws)."""

    __slots__ = ("_buf", "_i", "_rng")

    def __init__(self, rng: np.random.Generator) -> None:
        self._rng = rng
        self._buf: list[float] = []
        self._i = 0

    def next3(self) -> tuple[float, float, float]:
        i = self._i
        if i + 3 > len(self._buf):
            self._buf = self._rng.standard_normal(4095).tolist()
            i = 0
        self._i = i + 3
        b = self._buf
        return b[i], b[i + 1], b[i + 2]


def _triple(values: Iterable[int]) -> tuple[int, int, int]:
    x, y, z = values
    return x, y, z


def _clip(value: float, lo: int, hi: int) -> int:
    n = round(value)
    return lo if n < lo else hi if n > hi else n


class Gy80:
    """The accelerometer, gyro and magnetometer on one board, with their registers."""

    def __init__(self, bike: BikeParams, sensors: SensorParams, rng: np.random.Generator) -> None:
        self._noise = _Noise(rng)
        self._height = bike.imu_height_m
        self._offset = math.radians(bike.imu_offset_deg)
        a, gy, m = sensors.accel, sensors.gyro, sensors.mag
        self.accel_period_s = 1.0 / a.odr_hz
        self.gyro_period_s = 1.0 / gy.odr_hz
        self.mag_period_s = 1.0 / m.odr_hz
        chips = chip_counts(sensors)
        self._a_scale = list(chips.accel_counts_per_m_s2)
        self._a_bias = list(chips.accel_bias)
        self._a_noise = chips.accel_noise
        self._g_scale = list(chips.gyro_counts_per_rad_s)
        self._g_bias = list(chips.gyro_bias)
        self._g_noise = chips.gyro_noise
        self._m_bias = list(chips.mag_bias)
        self._m_noise = chips.mag_noise
        self._m_north = m.field_north_ga * MAG_NOMINAL_LSB_PER_GAUSS
        self._m_down = m.field_down_ga * MAG_NOMINAL_LSB_PER_GAUSS
        self._m_motor = m.motor_disturbance_mga_a / 1000 * MAG_NOMINAL_LSB_PER_GAUSS
        self.accel: tuple[int, int, int] = (0, 0, 0)
        self.gyro: tuple[int, int, int] = (0, 0, 0)
        self.mag: tuple[int, int, int] = (0, 0, 0)

    def specific_force_m_s2(
        self, lean_rad: float, rate_rad_s: float, accel_rad_s2: float
    ) -> tuple[float, float, float]:
        """What an ideal accelerometer on the board feels, along board x, y, z (m/s²)."""
        h = self._height
        s, c = math.sin(lean_rad), math.cos(lean_rad)
        # World acceleration of the mount point plus gravity's reaction (0, +g).
        ax = h * (-c * accel_rad_s2 + s * rate_rad_s * rate_rad_s)
        ay = h * (-s * accel_rad_s2 - c * rate_rad_s * rate_rad_s) + G_M_S2
        psi = lean_rad + self._offset
        sp, cp = math.sin(psi), math.cos(psi)
        return (0.0, ax * cp + ay * sp, -ax * sp + ay * cp)

    def sample_accel(self, lean_rad: float, rate_rad_s: float, accel_rad_s2: float) -> None:
        """The ADXL345 latches a new reading (call at its output data rate)."""
        _, fy, fz = self.specific_force_m_s2(lean_rad, rate_rad_s, accel_rad_s2)
        n0, n1, n2 = self._noise.next3()
        sc, bi, sd = self._a_scale, self._a_bias, self._a_noise
        x = round(bi[0] + sd * n0)
        y = round(fy * sc[1] + bi[1] + sd * n1)
        z = round(fz * sc[2] + bi[2] + sd * n2)
        self.accel = (
            ACCEL_MIN if x < ACCEL_MIN else ACCEL_MAX if x > ACCEL_MAX else x,
            ACCEL_MIN if y < ACCEL_MIN else ACCEL_MAX if y > ACCEL_MAX else y,
            ACCEL_MIN if z < ACCEL_MIN else ACCEL_MAX if z > ACCEL_MAX else z,
        )

    def sample_gyro(self, rate_rad_s: float) -> None:
        """The L3G4200D latches a new reading (call at its output data rate)."""
        n0, n1, n2 = self._noise.next3()
        sc, bi, sd = self._g_scale, self._g_bias, self._g_noise
        x = round(rate_rad_s * sc[0] + bi[0] + sd * n0)
        y = round(bi[1] + sd * n1)
        z = round(bi[2] + sd * n2)
        self.gyro = (
            GYRO_MIN if x < GYRO_MIN else GYRO_MAX if x > GYRO_MAX else x,
            GYRO_MIN if y < GYRO_MIN else GYRO_MAX if y > GYRO_MAX else y,
            GYRO_MIN if z < GYRO_MIN else GYRO_MAX if z > GYRO_MAX else z,
        )

    def sample_mag(self, lean_rad: float, motor_current_a: float) -> None:
        """The HMC5883L latches a new reading, stored in register order X, Z, Y."""
        n = self._noise.next3()
        psi = lean_rad + self._offset
        bx = -self._m_north
        by = -self._m_down * math.sin(psi)
        bz = -self._m_down * math.cos(psi) + self._m_motor * motor_current_a
        sd, bi = self._m_noise, self._m_bias
        x = round(bx + bi[0] + sd * n[0])
        y = round(by + bi[1] + sd * n[1])
        z = round(bz + bi[2] + sd * n[2])
        self.mag = _triple(v if MAG_MIN <= v <= MAG_MAX else MAG_OVERFLOW for v in (x, z, y))

    def held_accel(self, force_m_s2: tuple[float, float, float]) -> tuple[int, int, int]:
        """One accelerometer reading (counts, with noise) of the board held still so that it
        feels ``force_m_s2`` along board x, y, z: a step of the six-position calibration.
        Latches nothing."""
        n = self._noise.next3()
        sc, bi, sd = self._a_scale, self._a_bias, self._a_noise
        return _triple(
            _clip(force_m_s2[k] * sc[k] + bi[k] + sd * n[k], ACCEL_MIN, ACCEL_MAX)
            for k in range(3))

    def at_rest(self, board_angle_rad: float, axis: str = "x") -> None:
        """Latch every sensor with the board held still in a jig, rotated about ``axis``.

        Used by the calibration procedure: the board is off the bike, so the frame's
        motion and the mount offset do not apply. ``axis`` picks the rotation axis.
        """
        g = G_M_S2
        s, c = math.sin(board_angle_rad), math.cos(board_angle_rad)
        if axis == "x":
            f = (0.0, g * s, g * c)
        elif axis == "y":
            f = (-g * s, 0.0, g * c)
        else:
            raise ValueError("axis must be 'x' or 'y'")
        n = self._noise.next3()
        sc, bi, sd = self._a_scale, self._a_bias, self._a_noise
        self.accel = _triple(
            _clip(f[k] * sc[k] + bi[k] + sd * n[k], ACCEL_MIN, ACCEL_MAX) for k in range(3)
        )
        self.sample_gyro(0.0)


def encoder_count(wheel_angle_rad: float, counts_per_rev: int) -> int:
    """The quadrature counter's value for this wheel angle relative to the frame."""
    return math.floor(wheel_angle_rad / (2 * math.pi) * counts_per_rev)
