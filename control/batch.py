"""The brain for N bikes at once: the same laws as control/brain.py, as numpy arrays.

One ``BatchBrain.update`` is one pass of the loop for every bike: raw counts and dt in
(accelerometer x, y, z, gyro x, encoder, as sim/batch.py's ``BatchPlant`` reads them),
the L298's pins out, as arrays of shape (N,). The counts become SI values through
control/calibration.py, the scalar brain's conversion, with each bike's own calibration
(``BatchBrainConfig.calibration``, its fields arrays of shape (N,)). Each bike may have
its own gains, limits and calibration; every bike of one brain runs the same controller
kind and estimator kind.

| piece            | as in                         | here                                         |
|------------------|-------------------------------|----------------------------------------------|
| counts to SI     | control/calibration.py        | the same ``Calibration``, on arrays          |
| estimator        | control/filters.py            | complementary, gravity, gyro, or ``true``    |
| wheel speed      | Brain.update                  | encoder difference, low-passed               |
| tilt cutoff      | control/safety.py             | the same hysteresis, per bike                |
| off, seed        | control/controllers.py        | coast; PWM = c·θ² (θ in degrees)             |
| pid, pid_wheel   | control/pid.py, controllers   | D on the gyro rate through the low-pass,     |
|                  |                               | clamped integral, wheel term before the clamp |
| lqr              | StateFeedback                 | τ = k·[θ, θ̇, φ̇]                               |
| torque to pins   | control/driver.py             | back-EMF compensation, duty limit, rounding  |

``true`` is no estimator but an oracle: ``update``'s ``lean_true`` (the body's true lean,
which no real brain has) is used as the lean, for studies of the gains alone (``bikelab
sweep --sensors true``); the gyro and encoder counts still come through the border. It
is the only input that does not.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from control.calibration import Calibration
from control.driver import ACCEL_ALPHA, MARGIN_COUNTS

if TYPE_CHECKING:
    from control.brain import BrainConfig

PWM_MAX = 255
KINDS = ("off", "seed", "pid", "pid_wheel", "lqr")
ESTIMATORS = ("true", "complementary", "gravity", "gyro")


@dataclass(frozen=True)
class BatchBrainConfig:
    """Per-bike settings, each an array of shape (N,) (or a scalar for all)."""

    kind: str
    estimator: str
    kp_nm_rad: np.ndarray
    ki_nm_rad_s: np.ndarray
    kd_nm_s_rad: np.ndarray
    kw_nm_s_rad: np.ndarray
    d_filter_hz: np.ndarray
    integral_limit_nm: np.ndarray
    output_limit_pct: np.ndarray
    seed_gain_pwm_deg2: np.ndarray
    lqr_gains: np.ndarray  # (N, 3): τ = k·[θ, θ̇, φ̇]
    complementary_alpha: np.ndarray
    accel_lowpass_alpha: np.ndarray
    accel_trust_window_g: np.ndarray
    wheel_speed_alpha: np.ndarray
    tilt_cutoff_deg: np.ndarray
    rearm_deg: np.ndarray
    rearm_hold_s: np.ndarray
    brake_on_stop: np.ndarray  # bool: the cutoff brakes (else coasts)
    counts_per_rev: np.ndarray
    # The motor as the firmware is told it.
    k_t_nm_a: np.ndarray
    k_e_v_s_rad: np.ndarray
    resistance_ohm: np.ndarray
    supply_v: np.ndarray
    current_limit_a: np.ndarray
    # Counts to SI per bike (fields of arrays, ``Calibration.stack``); nominal by default.
    calibration: Calibration = field(default_factory=Calibration)

    @classmethod
    def from_configs(cls, configs: Sequence[BrainConfig], estimator: str | None = None
                     ) -> BatchBrainConfig:
        """One column per setting from each bike's ``BrainConfig`` (all of one kind).

        ``estimator`` overrides the configs' estimator kind (``"true"``: the oracle).
        Each config's ``calibration`` is its bike's.
        """
        if not configs:
            raise ValueError("need at least one bike")
        kind = configs[0].controller.kind
        if any(c.controller.kind != kind for c in configs):
            raise ValueError("every bike of a batch brain runs the same controller kind")

        def col(get: Callable[[BrainConfig], float]) -> np.ndarray:
            return np.array([get(c) for c in configs], dtype=float)

        return cls(
            kind=kind,
            estimator=estimator or configs[0].estimator.kind,
            kp_nm_rad=col(lambda c: c.controller.kp_nm_rad),
            ki_nm_rad_s=col(lambda c: c.controller.ki_nm_rad_s),
            kd_nm_s_rad=col(lambda c: c.controller.kd_nm_s_rad),
            kw_nm_s_rad=col(lambda c: c.controller.kw_nm_s_rad),
            d_filter_hz=col(lambda c: c.controller.d_filter_hz),
            integral_limit_nm=col(lambda c: c.controller.integral_limit_nm),
            output_limit_pct=col(lambda c: c.controller.output_limit_pct),
            seed_gain_pwm_deg2=col(lambda c: c.controller.seed_gain_pwm_deg2),
            lqr_gains=np.array([c.lqr_gains or (0.0, 0.0, 0.0) for c in configs], dtype=float),
            complementary_alpha=col(lambda c: c.estimator.complementary_alpha),
            accel_lowpass_alpha=col(lambda c: c.estimator.accel_lowpass_alpha),
            accel_trust_window_g=col(lambda c: c.estimator.accel_trust_window_g),
            wheel_speed_alpha=col(lambda c: c.estimator.wheel_speed_alpha),
            tilt_cutoff_deg=col(lambda c: c.safety.tilt_cutoff_deg),
            rearm_deg=col(lambda c: c.safety.rearm_deg),
            rearm_hold_s=col(lambda c: c.safety.rearm_hold_s),
            brake_on_stop=np.array([c.stop_mode == "brake" for c in configs]),
            counts_per_rev=col(lambda c: c.counts_per_rev),
            k_t_nm_a=col(lambda c: c.motor.k_t_nm_a),
            k_e_v_s_rad=col(lambda c: c.motor.k_e_v_s_rad),
            resistance_ohm=col(lambda c: c.motor.resistance_ohm),
            supply_v=col(lambda c: c.motor.supply_v),
            current_limit_a=col(lambda c: c.motor.current_limit_a),
            calibration=Calibration.stack([c.calibration for c in configs]),
        )

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"controller kind {self.kind!r} is not one of {', '.join(KINDS)}")
        if self.estimator not in ESTIMATORS:
            raise ValueError(f"estimator {self.estimator!r} has no batch form "
                             f"(one of {', '.join(ESTIMATORS)})")


class BatchBrain:
    """``update(accel_counts, gyro_x_counts, encoder_count, dt) -> pins``.

    All state is in plain arrays: the lean estimate, the accelerometer's low-pass, the
    D term's filter, the integral, the wheel speed filter, the tilt cutoff.
    """

    def __init__(self, config: BatchBrainConfig, n: int) -> None:
        self.config = config
        self.n = n
        c = config

        def arr(v: npt.ArrayLike) -> np.ndarray:
            return np.broadcast_to(np.asarray(v, dtype=float), (n,)).copy()

        self.kp, self.ki, self.kd = arr(c.kp_nm_rad), arr(c.ki_nm_rad_s), arr(c.kd_nm_s_rad)
        self.kw = arr(c.kw_nm_s_rad) if c.kind == "pid_wheel" else np.zeros(n)
        self.torque_limit_nm = arr(c.k_t_nm_a) * arr(c.current_limit_a)
        self.current_limit_a = arr(c.current_limit_a)
        self.max_duty = arr(c.output_limit_pct) / 100.0
        self.seed_max_pwm = np.round(PWM_MAX * arr(c.output_limit_pct) / 100.0)
        self.lqr = np.broadcast_to(np.asarray(c.lqr_gains, dtype=float), (n, 3)).copy()
        self.k_t, self.k_e, self.r = arr(c.k_t_nm_a), arr(c.k_e_v_s_rad), arr(c.resistance_ohm)
        self.supply = arr(c.supply_v)
        self.d_tau_s = 1.0 / (2.0 * math.pi * arr(c.d_filter_hz))
        self.i_limit = arr(c.integral_limit_nm)
        self.cpr = arr(c.counts_per_rev)
        self.cutoff = np.radians(arr(c.tilt_cutoff_deg))
        self.rearm = np.radians(arr(c.rearm_deg))
        self.hold = arr(c.rearm_hold_s)
        self.brake = np.broadcast_to(np.asarray(c.brake_on_stop, dtype=bool), (n,)).copy()
        self.alpha = arr(c.complementary_alpha)
        self.acc_alpha = arr(c.accel_lowpass_alpha)
        self.window = arr(c.accel_trust_window_g)
        self.wheel_alpha = arr(c.wheel_speed_alpha)
        self.calibration = c.calibration
        self.reset()

    def reset(self) -> None:
        n = self.n
        self.started = False
        self.lean_rad = np.zeros(n)
        self.acc_x = np.zeros(n)
        self.acc_y = np.zeros(n)
        self.acc_z = np.zeros(n)
        self.derivative = np.zeros(n)
        self.integral = np.zeros(n)
        self.saturated = np.zeros(n, dtype=bool)
        self.last_out = np.zeros(n)
        self.prev_count = np.zeros(n)
        self.wheel_speed_rad_s = np.zeros(n)
        self.drive_prev = np.zeros(n)  # the speed the driver was last given
        self.drive_change = np.zeros(n)  # its change per period, low-passed
        self._bound_dt: float | None = None  # the current bound's, for one dt
        self._bound = np.zeros(n)
        self.armed = np.ones(n, dtype=bool)
        self.held_s = np.zeros(n)
        self.torque_nm = np.zeros(n)

    # -- pieces of the loop -------------------------------------------------------------

    def _estimate(self, lean_true: np.ndarray | None, acc_x: np.ndarray | None,
                  acc_y: np.ndarray | None, acc_z: np.ndarray | None, gyro: np.ndarray,
                  dt: float) -> np.ndarray:
        kind = self.config.estimator
        if kind == "true":
            return np.asarray(lean_true, dtype=float)
        # Every estimator but the true one is given the accelerometer (``update``).
        assert acc_x is not None and acc_y is not None and acc_z is not None
        if not self.started:
            self.acc_x = np.array(acc_x, dtype=float)
            self.acc_y, self.acc_z = np.array(acc_y, dtype=float), np.array(acc_z, dtype=float)
        else:
            a = self.acc_alpha
            b = 1.0 - a
            self.acc_x = a * acc_x + b * self.acc_x
            self.acc_y = a * acc_y + b * self.acc_y
            self.acc_z = a * acc_z + b * self.acc_z
        acc_angle: np.ndarray = np.arctan2(self.acc_y, self.acc_z)
        if kind == "gravity":
            return acc_angle
        if not self.started:
            return acc_angle
        predicted: np.ndarray = self.lean_rad + gyro * dt
        if kind == "gyro":
            return predicted
        norm = np.sqrt(self.acc_x**2 + self.acc_y**2 + self.acc_z**2)
        trusted = np.abs(norm - 1.0) <= self.window
        a = self.alpha
        blended: np.ndarray = np.where(trusted, a * predicted + (1.0 - a) * acc_angle, predicted)
        return blended

    def _safety(self, dt: float) -> np.ndarray:
        lean = np.abs(self.lean_rad)
        armed = self.armed
        trip = armed & (lean > self.cutoff)
        inside = ~armed & (lean < self.rearm)
        self.held_s = np.where(armed, np.where(trip, 0.0, self.held_s),
                               np.where(inside, self.held_s + dt, 0.0))
        rearm = inside & (self.held_s >= self.hold)
        armed_now: np.ndarray = (armed & ~trip) | rearm
        return armed_now

    def torque_to_pins(self, torque_nm: np.ndarray, wheel_speed_rad_s: np.ndarray,
                       dt: float = math.inf) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """control/driver.py's ``TorqueDriver.command`` for every bike (one encoder count
        per control period ``dt`` is the unit of the bound's margin; no dt, no margin)."""
        # The current bound from the encoder speed expected over the coming period.
        change = self.drive_change + ACCEL_ALPHA * (
            (wheel_speed_rad_s - self.drive_prev) - self.drive_change)
        ahead = wheel_speed_rad_s + change
        self.drive_change = np.where(self.armed, change, self.drive_change)
        self.drive_prev = np.where(self.armed, wheel_speed_rad_s, self.drive_prev)
        if dt != self._bound_dt:  # the bound depends on dt alone: worked out once per dt
            step = 2.0 * math.pi / (self.cpr * dt)
            self._bound = np.maximum(self.current_limit_a * self.r - self.k_e * MARGIN_COUNTS * step, 0.0)
            self._bound_dt = dt
        bound = self._bound
        over = np.minimum(np.maximum(torque_nm * self.r / self.k_t, -bound), bound)
        volts = over + self.k_e * ahead
        with np.errstate(divide="ignore", invalid="ignore"):
            duty = np.where(self.supply > 0, np.minimum(np.abs(volts) / self.supply, self.max_duty), 0.0)
        pwm = np.round(duty * PWM_MAX)
        forward = volts > 0
        on = pwm > 0
        return (np.where(on & forward, 1, 0), np.where(on & ~forward, 1, 0), pwm)

    def _pid(self, lean: np.ndarray, rate: np.ndarray, wheel: np.ndarray, dt: float
             ) -> np.ndarray:
        a = dt / (dt + self.d_tau_s)
        self.derivative = self.derivative + a * (rate - self.derivative)
        ki = self.ki
        has_i = ki > 0.0
        grow = lean * dt
        pushing_out = self.saturated & ((grow > 0) == (self.last_out > 0))
        integral = np.where(pushing_out, self.integral, self.integral + grow)
        with np.errstate(divide="ignore", invalid="ignore"):
            i_max = np.where(has_i, self.i_limit / np.where(has_i, ki, 1.0), 0.0)
        self.integral = np.where(has_i, np.minimum(np.maximum(integral, -i_max), i_max), 0.0)
        out = self.kp * lean + ki * self.integral + self.kd * self.derivative + self.kw * wheel
        lim = self.torque_limit_nm
        self.saturated = np.abs(out) >= lim
        bounded: np.ndarray = np.minimum(np.maximum(out, -lim), lim)
        self.last_out = bounded
        return bounded

    def _reset_controller(self, mask: np.ndarray) -> None:
        if not mask.any():
            return
        for name in ("derivative", "integral", "last_out", "torque_nm"):
            setattr(self, name, np.where(mask, 0.0, getattr(self, name)))
        self.saturated = self.saturated & ~mask

    # -- one pass -----------------------------------------------------------------------

    def update(self, accel: Sequence[np.ndarray], gyro_x: np.ndarray, encoder_count: np.ndarray,
               dt: float, lean_true: np.ndarray | None = None
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Raw counts in (``accel``: the accelerometer's x, y, z; ``gyro_x``; the encoder),
        (in1, in2, pwm) arrays out, as the scalar ``Brain.update``. The accelerometer's x
        (along the roll axis) enters only its |a| for the trust window, as in the scalar
        filter. ``lean_true``: the oracle's lean, for the ``true`` estimator only."""
        c = self.config
        cal = self.calibration
        gyro = cal.gyro_x_rad_s(gyro_x)
        if c.estimator == "true":
            if lean_true is None:
                raise ValueError("the true estimator needs lean_true, the body's true lean")
            acc_x = acc_y = acc_z = None
        else:
            acc_x, acc_y, acc_z = cal.accel_g(accel)
        self.lean_rad = self._estimate(lean_true, acc_x, acc_y, acc_z, gyro, dt)
        count = np.asarray(encoder_count, dtype=float)
        raw = (count - self.prev_count) * (2.0 * math.pi / self.cpr) / dt if self.started \
            else np.zeros(self.n)
        self.prev_count = count
        if self.started:
            wa = self.wheel_alpha
            self.wheel_speed_rad_s = wa * raw + (1.0 - wa) * self.wheel_speed_rad_s
        else:
            self.wheel_speed_rad_s = raw
        self.started = True

        was_armed = self.armed
        self.armed = self._safety(dt)
        self._reset_controller(was_armed & ~self.armed)

        lean, wheel = self.lean_rad, self.wheel_speed_rad_s
        rate = gyro
        if c.kind == "off":
            in1 = in2 = pwm = np.zeros(self.n)
        elif c.kind == "seed":
            deg = np.degrees(lean)
            self.torque_nm = np.asarray(c.seed_gain_pwm_deg2) * np.sin(lean)
            pwm = np.minimum(np.round(np.asarray(c.seed_gain_pwm_deg2) * deg * deg), self.seed_max_pwm)
            on = pwm > 0
            in1, in2 = np.where(on & (deg > 0), 1, 0), np.where(on & ~(deg > 0), 1, 0)
            pwm = np.where(on, pwm, 0.0)
        else:
            if c.kind == "lqr":
                k = self.lqr
                tau = k[:, 0] * lean + k[:, 1] * rate + k[:, 2] * wheel
            else:
                # Only armed bikes run the PID (a disarmed brain does not call it).
                keep = [self.derivative, self.integral, self.saturated, self.last_out]
                tau = self._pid(lean, rate, wheel, dt)
                off = ~self.armed
                if off.any():
                    self.derivative = np.where(off, keep[0], self.derivative)
                    self.integral = np.where(off, keep[1], self.integral)
                    self.saturated = np.where(off, keep[2], self.saturated)
                    self.last_out = np.where(off, keep[3], self.last_out)
            self.torque_nm = np.where(self.armed, tau, self.torque_nm)
            in1, in2, pwm = self.torque_to_pins(tau, raw, dt)
        stop_pwm = np.where(self.brake, float(PWM_MAX), 0.0)
        a = self.armed
        return (np.where(a, in1, 0), np.where(a, in2, 0), np.where(a, pwm, stop_pwm))

