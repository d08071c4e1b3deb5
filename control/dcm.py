"""The DCM complementary filter of the design document's Part 4 (after Starlino).

State
    The rows of DCM^G: the world's versors I (north), J (west) and K (zenith), each
    expressed in board coordinates. Lean is the roll of K about the board's x axis:
    atan2(K_y, K_z).

Update, every step
    1. Rotation the gyro saw:       dθ_g = −ω·dt
       (the document's ω is "the world rotating about the device", the opposite sense of
       a right-handed rate gyro's reading, hence the minus).
    2. Rotation the accelerometer implies: dθ_a = K₀ × (K_A − K₀), K_A = a/|a|
       (our ADXL345 reads specific force, +1 g toward the zenith, so K_A = +a/|a|).
    3. Rotation the magnetometer implies:  dθ_m = I₀ × (I_M − I₀), I_M = the horizontal
       part of the field, normalised (used only when s_m > 0 and a reading is given).
    4. Weighted mean: dθ = (s_a·dθ_a + s_g·dθ_g + s_m·dθ_m)/(s_a + s_g + s_m).
    5. Rotate each versor: V₁ = V₀ + dθ × V₀.
    6. Renormalise: e = I·J; I' = I − (e/2)·J, J' = J − (e/2)·I, K' = I' × J'; then scale
       each row by ½·(3 − r·r).

The accelerometer's weight is dropped for a step when |a| is far from 1 g.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from control.filters import LowPass3, accel_trusted

Vec = tuple[float, float, float]


def cross(a: Sequence[float], b: Sequence[float]) -> Vec:
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def dot(a: Sequence[float], b: Sequence[float]) -> float:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _unit(v: Sequence[float]) -> Vec | None:
    n = math.sqrt(dot(v, v))
    if n < 1e-9:
        return None
    return (v[0] / n, v[1] / n, v[2] / n)


def renormalize(i: Vec, j: Vec) -> tuple[Vec, Vec, Vec]:
    """Make I, J orthogonal (sharing the error), K = I × J, then unit rows (docs/physics.md#dcm)."""
    e = dot(i, j)
    i2 = (i[0] - 0.5 * e * j[0], i[1] - 0.5 * e * j[1], i[2] - 0.5 * e * j[2])
    j2 = (j[0] - 0.5 * e * i[0], j[1] - 0.5 * e * i[1], j[2] - 0.5 * e * i[2])
    k2 = cross(i2, j2)
    rows = []
    for r in (i2, j2, k2):
        s = 0.5 * (3.0 - dot(r, r))
        rows.append((r[0] * s, r[1] * s, r[2] * s))
    return rows[0], rows[1], rows[2]


class Dcm:
    """The document's DCM filter, holding I, J, K of the world in board coordinates."""

    def __init__(
        self,
        accel_weight: float = 0.02,
        gyro_weight: float = 1.0,
        mag_weight: float = 0.0,
        lowpass_alpha: float = 1.0,
        trust_window_g: float = 0.2,
    ) -> None:
        self.s_a = accel_weight
        self.s_g = gyro_weight
        self.s_m = mag_weight
        self.lowpass = LowPass3(lowpass_alpha)
        self.trust_window_g = trust_window_g
        self.i: Vec = (1.0, 0.0, 0.0)
        self.j: Vec = (0.0, 1.0, 0.0)
        self.k: Vec = (0.0, 0.0, 1.0)
        self._started = False
        self.lean_rad = 0.0

    @property
    def matrix(self) -> tuple[Vec, Vec, Vec]:
        """DCM^G with rows I^B, J^B, K^B."""
        return (self.i, self.j, self.k)

    def _start(self, accel: Sequence[float]) -> None:
        k = _unit(accel) or (0.0, 0.0, 1.0)
        # North: the board's −x axis (the bike's heading), made horizontal.
        ref = (-1.0, 0.0, 0.0)
        i = _unit([ref[n] - dot(ref, k) * k[n] for n in range(3)]) or (0.0, 1.0, 0.0)
        self.i, self.j, self.k = i, cross(k, i), k
        self._started = True

    def update(self, accel_g: Sequence[float], gyro_rad_s: Sequence[float],
               mag: Sequence[float] | None, dt: float) -> float:
        accel = self.lowpass.update(accel_g)
        if not self._started:
            self._start(accel)
        i0, j0, k0 = self.i, self.j, self.k
        d_g = (-gyro_rad_s[0] * dt, -gyro_rad_s[1] * dt, -gyro_rad_s[2] * dt)
        total = self.s_g
        d = [self.s_g * d_g[0], self.s_g * d_g[1], self.s_g * d_g[2]]
        k_a = _unit(accel) if accel_trusted(accel, self.trust_window_g) else None
        if k_a is not None and self.s_a > 0.0:
            d_a = cross(k0, (k_a[0] - k0[0], k_a[1] - k0[1], k_a[2] - k0[2]))
            d = [d[n] + self.s_a * d_a[n] for n in range(3)]
            total += self.s_a
        if mag is not None and self.s_m > 0.0:
            horiz = [mag[n] - dot(mag, k0) * k0[n] for n in range(3)]
            i_m = _unit(horiz)
            if i_m is not None:
                d_m = cross(i0, (i_m[0] - i0[0], i_m[1] - i0[1], i_m[2] - i0[2]))
                d = [d[n] + self.s_m * d_m[n] for n in range(3)]
                total += self.s_m
        dtheta = (d[0] / total, d[1] / total, d[2] / total)
        i1 = _add(i0, cross(dtheta, i0))
        j1 = _add(j0, cross(dtheta, j0))
        self.i, self.j, self.k = renormalize(i1, j1)
        self.lean_rad = math.atan2(self.k[1], self.k[2])
        return self.lean_rad

    def orthonormality_error(self) -> float:
        """Largest deviation of DCM·DCMᵀ from the identity."""
        rows = self.matrix
        return max(
            abs(dot(rows[a], rows[b]) - (1.0 if a == b else 0.0))
            for a in range(3) for b in range(3)
        )


def _add(a: Vec, b: Vec) -> Vec:
    return (a[0] + b[0], a[1] + b[1], a[2] + b[2])
