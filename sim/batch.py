"""N bikes at once: the roll-plane body, motor and L298 bridge as numpy arrays.

This is a second implementation of the physics in sim/bike.py (pymunk) and sim/motor.py,
written for many bikes at once (a gain map, a push bisection). Tests hold it against the
first: the same stands/falls verdict and fall times, over a grid of gains.

Model (docs/physics.md; the same equations as sim/reference.py)
    Each bike is an inverted pendulum on its tyre contact line with a reaction wheel:

        J_p·θ̈ = m·g·l·sin θ − τ + F·h·cos θ      (frame, about the contact line)
        I_w·(θ̈ + φ̈) = τ                           (wheel, about its axle)

    τ is the motor's net torque on the wheel (the frame gets −τ), F a push's horizontal
    force at height h (positive to the left, i.e. toward +lean).
    Stepping copies pymunk's order at the same dt: positions first from the velocities of
    the step before, then the velocities from the forces at the new position, with the
    motor's torque taken from the relative wheel speed before the step.

The motor and bridge (``bridge_torque``, the one place the law lives)
    | bridge state       | pins                 | current i                        |
    |--------------------|----------------------|----------------------------------|
    | coast              | pwm = 0              | 0                                |
    | brake              | in1 = in2, pwm > 0   | −d·k_e·ω/R                       |
    | forward / reverse  | in1 ≠ in2, pwm > 0   | (±d·V_supply − k_e·ω)/R          |

    with no clamp (the L298 has no current limit; the brain bounds the duty), τ = k_t·i −
    b·ω, ω the wheel's speed relative to the frame, d = pwm/255,
    V_supply = max(V_batt − V_drop, 0): as sim/motor.py.

State (arrays of shape (N,))
    | name                 | meaning                                    | unit   |
    |----------------------|--------------------------------------------|--------|
    | lean_rad             | θ, frame lean from vertical (+ tips left)  | rad    |
    | lean_rate_rad_s      | θ̇                                          | rad/s  |
    | wheel_abs_speed_rad_s| θ̇ + φ̇, wheel speed in the world             | rad/s  |
    | wheel_angle_rad      | φ, wheel angle relative to the frame       | rad    |
    | fallen               | the chassis has touched the ground         | bool   |

    ``wheel_speed_rad_s`` (φ̇) and the sensors' inputs are properties.

Start and end
    Each bike starts at rest at its own lean. A bike whose |θ| reaches its fall angle
    (the chassis corner on the ground, ``BikeParams.fall_lean_deg``) lies there: its
    state is frozen at that angle from then on.

Pushes
    As sim/bike.py: an impulse J at height h spread as a constant force J/(n·dt) over n
    physics steps, the force's lever arm h·cos θ taken at the start of each step.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, fields

import numpy as np

from sim.params import G_M_S2, BikeParams, MotorParams, PhysicsParams, SensorParams

PWM_MAX = 255


@dataclass(frozen=True)
class BatchBody:
    """Per-bike constants, each an array of shape (N,), derived from the body's sections."""

    pivot_inertia_kgm2: np.ndarray
    gravity_moment_nm: np.ndarray
    wheel_spin_inertia_kgm2: np.ndarray
    fall_lean_rad: np.ndarray
    push_height_m: np.ndarray
    imu_height_m: np.ndarray
    imu_offset_rad: np.ndarray
    k_t_nm_a: np.ndarray
    k_e_v_s_rad: np.ndarray
    resistance_ohm: np.ndarray
    viscous_friction_nm_s_rad: np.ndarray
    supply_v: np.ndarray
    current_limit_a: np.ndarray
    no_load_speed_rad_s: np.ndarray

    @classmethod
    def from_sections(cls, bikes: Sequence[BikeParams], motors: Sequence[MotorParams]) -> BatchBody:
        """One row per bike from its BikeParams and MotorParams (derived values included)."""
        if len(bikes) != len(motors) or not bikes:
            raise ValueError("need one MotorParams per BikeParams, and at least one bike")

        def col(values) -> np.ndarray:
            return np.array(list(values), dtype=float)

        return cls(
            pivot_inertia_kgm2=col(b.pivot_inertia_kgm2 for b in bikes),
            gravity_moment_nm=col(b.gravity_moment_nm for b in bikes),
            wheel_spin_inertia_kgm2=col(b.wheel_spin_inertia_kgm2 for b in bikes),
            fall_lean_rad=col(math.radians(b.fall_lean_deg) for b in bikes),
            push_height_m=col(b.wheel_axle_height_m for b in bikes),
            imu_height_m=col(b.imu_height_m for b in bikes),
            imu_offset_rad=col(math.radians(b.imu_offset_deg) for b in bikes),
            k_t_nm_a=col(m.k_t_nm_a for m in motors),
            k_e_v_s_rad=col(m.k_e_v_s_rad for m in motors),
            resistance_ohm=col(m.resistance_ohm for m in motors),
            viscous_friction_nm_s_rad=col(m.viscous_friction_nm_s_rad for m in motors),
            supply_v=col(m.supply_v for m in motors),
            current_limit_a=col(m.current_limit_a for m in motors),
            no_load_speed_rad_s=col(m.no_load_speed_rad_s for m in motors),
        )

    @property
    def n(self) -> int:
        """Number of bikes."""
        return self.pivot_inertia_kgm2.shape[0]

    def take(self, index: np.ndarray) -> BatchBody:
        """The bikes at ``index`` (for re-running a subset)."""
        return BatchBody(**{f.name: getattr(self, f.name)[index] for f in fields(self)})


# ``bridge_torque`` is affine in the wheel speed for held pins (no current ceiling), which
# ``BatchWorld.advance`` uses; a law that is not (a clamp) must set this False.
BRIDGE_IS_AFFINE = True


def bridge_torque(in1: np.ndarray, in2: np.ndarray, pwm: np.ndarray, rel_speed_rad_s: np.ndarray,
                  body: BatchBody) -> tuple[np.ndarray, np.ndarray]:
    """The motor and L298 law: net torque on the wheel (N·m) and current (A) per bike.

    The one place the bridge is modelled here; it follows sim/motor.py's
    ``MotorModel.net_torque`` state by state (see the module docstring's table).
    """
    duty = np.clip(pwm, 0, PWM_MAX) / PWM_MAX
    ke_w = body.k_e_v_s_rad * rel_speed_rad_s
    drive_v = np.where(in1 > 0, body.supply_v, -body.supply_v) * duty
    current = np.where(in1 == in2, -duty * ke_w, drive_v - ke_w) / body.resistance_ohm
    current = np.where(duty > 0.0, current, 0.0)
    torque = body.k_t_nm_a * current - body.viscous_friction_nm_s_rad * rel_speed_rad_s
    return torque, current


@dataclass
class SensorNoise:
    """Noise and bias on what the brain reads, in SI (per bike arrays or scalars).

    The accelerometer's y and z (g) and the gyro's x (rad/s) get white noise of these
    standard deviations, and fixed biases; ``accel_lsb_per_g`` > 0 quantises the
    accelerometer to whole counts as the ADXL345 does; the gyro reads ``gyro_scale``
    times the true rate.
    """

    accel_sigma_g: float = 0.0
    gyro_sigma_rad_s: float = 0.0
    accel_bias_g: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gyro_bias_rad_s: float = 0.0
    accel_lsb_per_g: float = 0.0
    gyro_scale: float = 1.0

    @classmethod
    def from_schema(cls, sensors: SensorParams, nominal_accel: bool) -> SensorNoise:
        """The schema's noise densities at the chips' data rates; the accelerometer's bias
        stays only when the brain assumes nominal calibration (no factory values)."""
        a, g = sensors.accel, sensors.gyro
        bias = (a.bias.x / 1000, a.bias.y / 1000, a.bias.z / 1000) if nominal_accel else (0, 0, 0)
        return cls(
            accel_sigma_g=a.noise_ug_rthz * 1e-6 * math.sqrt(a.odr_hz / 2),
            gyro_sigma_rad_s=math.radians(g.noise_dps_rthz * math.sqrt(g.odr_hz / 2)),
            accel_bias_g=bias,
            gyro_bias_rad_s=0.0,  # measured at boot and removed, as the brain does
            accel_lsb_per_g=256.0,
            gyro_scale=1.0 + g.scale_error.x / 100,  # no calibration corrects it
        )


class BatchWorld:
    """N bikes stepped together at the physics rate (see the module docstring)."""

    def __init__(self, body: BatchBody, physics: PhysicsParams, lean_deg: np.ndarray | float) -> None:
        self.body = body
        self.dt = 1.0 / physics.rate_hz
        self.push_spread_steps = physics.push_spread_steps
        n = body.n
        lean = np.broadcast_to(np.radians(np.asarray(lean_deg, dtype=float)), (n,)).copy()
        if not np.all(np.isfinite(lean)) or np.any(np.abs(lean) >= math.pi / 2):
            raise ValueError("lean_deg must be finite and within ±90°")
        self.lean_rad = lean
        self.lean_rate_rad_s = np.zeros(n)
        self.wheel_abs_speed_rad_s = np.zeros(n)
        self.wheel_angle_rad = np.zeros(n)
        self.lean_accel_rad_s2 = np.zeros(n)  # over the last step, as the accelerometer sees it
        self.fallen = np.abs(lean) >= body.fall_lean_rad
        self._pins = (np.zeros(n), np.zeros(n), np.zeros(n))
        self.steps = 0
        self._push_force = np.zeros(n)
        self._push_steps_left = 0
        # Constants of the step, unpacked once.
        self._inv_jp = 1.0 / body.pivot_inertia_kgm2
        self._inv_iw = 1.0 / body.wheel_spin_inertia_kgm2

    @property
    def wheel_speed_rad_s(self) -> np.ndarray:
        """φ̇, each wheel's speed relative to its frame."""
        return self.wheel_abs_speed_rad_s - self.lean_rate_rad_s

    @property
    def motor_current_a(self) -> np.ndarray:
        """Each motor's current now, from the pins held over the last period (A)."""
        return bridge_torque(*self._pins, self.wheel_speed_rad_s, self.body)[1]

    @property
    def pushing(self) -> bool:
        """True while a push is still being delivered."""
        return self._push_steps_left > 0

    def push(self, impulse_ns: np.ndarray | float) -> None:
        """An impulse (N·s, positive to the left) at each bike's axle height, from now."""
        j = np.broadcast_to(np.asarray(impulse_ns, dtype=float), (self.body.n,))
        if not np.all(np.isfinite(j)):
            raise ValueError("push impulse must be finite")
        n = self.push_spread_steps
        self._push_force = j / (n * self.dt)
        self._push_steps_left = n

    def specific_force_g(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """What an ideal accelerometer on the board reads along its x, y, z (g), as
        sim/imu.py's ``specific_force_m_s2``: the mount point's motion plus gravity,
        turned by the mounting offset."""
        b = self.body
        h = b.imu_height_m
        th, w, acc = self.lean_rad, self.lean_rate_rad_s, self.lean_accel_rad_s2
        s, c = np.sin(th), np.cos(th)
        ax = h * (-c * acc + s * w * w)
        ay = h * (-s * acc - c * w * w) + G_M_S2
        psi = th + b.imu_offset_rad
        sp, cp = np.sin(psi), np.cos(psi)
        return (np.zeros_like(th), (ax * cp + ay * sp) / G_M_S2, (-ax * sp + ay * cp) / G_M_S2)

    def advance(self, steps: int, in1: np.ndarray, in2: np.ndarray, pwm: np.ndarray) -> None:
        """Run ``steps`` physics steps with each bike's bridge pins held."""
        b = self.body
        dt = self.dt
        if BRIDGE_IS_AFFINE:
            # The pins are held, so the law is τ = τ₀ − k·ω over the period: two terms
            # taken from ``bridge_torque`` itself, then two array operations a step.
            tau0, _ = bridge_torque(in1, in2, pwm, np.zeros(b.n), b)
            tau1, _ = bridge_torque(in1, in2, pwm, np.ones(b.n), b)
            slope = tau0 - tau1
        standing = (~self.fallen).astype(float)
        fall_at = np.where(self.fallen, np.inf, b.fall_lean_rad)
        g_dt = b.gravity_moment_nm * self._inv_jp * dt  # Δθ̇ per step per unit sin θ
        jp_dt = self._inv_jp * dt
        iw_dt = self._inv_iw * dt
        th, w, wa, phi = (self.lean_rad.copy(), self.lean_rate_rad_s.copy(),
                          self.wheel_abs_speed_rad_s.copy(), self.wheel_angle_rad.copy())
        w_old = w
        for _ in range(steps):
            rel = wa - w
            if BRIDGE_IS_AFFINE:
                tau = tau0 - slope * rel
            else:
                tau, _ = bridge_torque(in1, in2, pwm, rel, b)
            push = 0.0
            if self._push_steps_left:
                push = self._push_force * b.push_height_m * np.cos(th) * jp_dt
                self._push_steps_left -= 1
            # Positions from the previous velocities, then velocities from the torques
            # with gravity at the new position.
            th += w * dt
            phi += rel * dt
            w_old = w
            w = (w + g_dt * np.sin(th) - jp_dt * tau + push) * standing
            wa += iw_dt * tau
            down = np.abs(th) >= fall_at
            if down.any():
                th = np.where(down, np.sign(th) * b.fall_lean_rad, th)
                w = np.where(down, 0.0, w)
                standing = np.where(down, 0.0, standing)
                fall_at = np.where(down, np.inf, fall_at)
        self.lean_accel_rad_s2 = (w - w_old) / dt
        self._pins = (in1, in2, pwm)
        self.lean_rate_rad_s, self.wheel_abs_speed_rad_s, self.wheel_angle_rad = w, wa, phi
        self.lean_rad = th
        self.fallen = standing == 0.0
        self.steps += steps


def discrete_linear_model(bike: BikeParams, motor: MotorParams, dt: float
                          ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The linearised body about upright, sampled with a zero-order hold every ``dt``.

    x = [θ, θ̇, φ̇], u = τ (the motor's torque on the wheel, held over the period), with the
    bearing drag −b·φ̇. Returns (Φ, Γ, E, F): x⁺ = Φ·x + Γ·u, and the wheel's turn over
    the period Δφ = E·x + F·u (what an encoder counts), from the exponential of the
    augmented continuous model.
    """
    jp = bike.pivot_inertia_kgm2
    iw = bike.wheel_spin_inertia_kgm2
    a = bike.gravity_moment_nm / jp
    b = motor.viscous_friction_nm_s_rad
    # ẋ for [θ, θ̇, φ̇, φ] and u; net wheel torque is u − b·φ̇.
    m = np.zeros((5, 5))
    m[0, 1] = 1.0
    m[1, 0] = a
    m[1, 2] = b / jp
    m[1, 4] = -1.0 / jp
    m[2, 0] = -a
    m[2, 2] = -b * (1.0 / iw + 1.0 / jp)
    m[2, 4] = 1.0 / iw + 1.0 / jp
    m[3, 2] = 1.0
    from scipy.linalg import expm

    e = expm(m * dt)
    return e[:3, :3], e[:3, 4:5], e[3:4, :3], e[3:4, 4:5]
