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

Stepping: pymunk's step, in reduced coordinates
    pymunk moves each body's centre of mass along its velocity, then solves the two pivot
    joints for the velocities at the new angle, with each joint's position error
    corrected by its error bias (a share β = 1 − bias^dt of the error a step). Solved
    exactly (its 30 iterations converge), that step is, with θ_k, ω_k the frame's angle
    and rate, u = (−sin θ, cos θ) its up direction, K = 1 − I_com/J_p the share of J_p
    that is masses orbiting the contact line and β the share of the error corrected:

        θ_(k+1) = θ_k + ω_k·dt                       (and the wheel's angle likewise)
        E_(k+1) = (1 − β)·E_k + ω_k·dt·(ẑ×u_k) − (u_(k+1) − u_k)
        ω_(k+1) = ω_k − K·ω_k·(1 − cos Δθ) − K·(β/dt)·(ẑ×u_(k+1))·(E_(k+1) − E_k)
                  + (m·g·l·sin θ_(k+1) − τ + push)·dt/J_p

    E is the joints' position error per metre from the contact line (the chord a centre
    of mass moves along against the arc; it is the same vector for both joints, scaled by
    their heights), the second term the orbiting momentum met at the new angle, the third
    the error's correction. Without these two the step would be the textbook
    semi-implicit Euler, and a growing oscillation would leave pymunk's path in a few
    hundred steps; with them the two agree to round-off (tests/sim/test_batch.py).
    The torque is taken from the relative wheel speed before the step, as the scalar
    plant's motor is.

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
    Each bike starts at rest at its own lean. A bike is down in the step its chassis's
    lower corner touches the ground (the corner where pymunk has it: the joints' error
    lifts the frame by E·h, so this is at or a little past ``BikeParams.fall_lean_deg``);
    it then lies at the fall angle, its state frozen from then on.

Pushes
    As sim/bike.py: an impulse J at height h spread as a constant force J/(n·dt) over n
    physics steps, applied to the frame at the start of each step (its moment about the
    centre of mass, where the joint's error has it, and the force carried to the contact
    line at the new angle).

Sensors
    ``BatchImu`` is sim/imu.py's accelerometer and gyro in raw counts for N bikes, and
    ``NormalStream`` its noise: with a generator seeded as the scalar plant's, each
    reading gets the same numbers ``bikelab simulate`` draws for it.

The plant (``BatchPlant``: sim/plant.py's ``SimPlant`` for N bikes)
    The same interface shape: ``command(in1, in2, pwm)``, ``advance(steps)``, ``read()``
    (the registers as raw counts: accelerometer x, y, z, gyro x, encoder, arrays of shape
    (N,)), ``push``, ``still_gyro_samples(n)`` (the boot's gyro calibration) and the true
    state for metrics. It takes the same pins and gives the same counts as N scalar plants
    on one seed (tests/sim/test_batch.py): every sensor latches at t = 0, then after the
    first physics step at or past each of its due times (due times step by 1/ODR), each
    reading drawing its noise triple in the scalar plant's order; the encoder counts
    ⌊φ/2π · counts per rev⌋. The bikes of one plant share one sensor schedule (the same
    data rates). ``ideal=True``: sensors with no errors, read at the moment of ``read``:
    the true specific force and roll rate at the chips' nominal scales, unrounded and
    unsaturated (no bias, no noise, nothing latched), the encoder as above; the brain's
    nominal calibration turns them back into the true values.

Size
    Over 400 lines: the body, its bridge, its sensors and the plant that schedules them
    are one batch twin of sim/bike.py, sim/motor.py, sim/imu.py and sim/plant.py, each
    piece held against its scalar original by the same tests, and the hot loop reads
    their private state.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, fields

import numpy as np

from sim.imu import (
    ACCEL_MAX,
    ACCEL_MIN,
    GYRO_MAX,
    GYRO_MIN,
    ChipCounts,
    chip_counts,
)
from sim.params import G_M_S2, BikeParams, MotorParams, PhysicsParams, SensorParams

PWM_MAX = 255
# pymunk's joints remove this fraction of their position error per second (Chipmunk's
# default error bias, (1 − 0.1)^60 in single precision); sim/bike.py keeps the default.
JOINT_ERROR_BIAS = 0.0017970074436457143
FALL_TEST_MARGIN_RAD = 0.01
# A board with no errors (the chips' nominal scales; no bias, no noise): ideal sensors.
_IDEAL_CHIPS = ChipCounts(accel_gain=(1.0, 1.0, 1.0), accel_bias=(0.0, 0.0, 0.0), accel_noise=0.0,
                          gyro_gain=(1.0, 1.0, 1.0), gyro_bias=(0.0, 0.0, 0.0), gyro_noise=0.0,
                          mag_bias=(0.0, 0.0, 0.0), mag_noise=0.0)
IDEAL_ACCEL_COUNTS_PER_M_S2 = _IDEAL_CHIPS.accel_counts_per_m_s2[1]
IDEAL_GYRO_COUNTS_PER_RAD_S = _IDEAL_CHIPS.gyro_counts_per_rad_s[0]


@dataclass(frozen=True)
class BatchBody:
    """Per-bike constants, each an array of shape (N,), derived from the body's sections."""

    pivot_inertia_kgm2: np.ndarray
    orbit_fraction: np.ndarray  # share of J_p from masses orbiting the contact line
    body_com_height_m: np.ndarray
    gravity_moment_nm: np.ndarray
    wheel_spin_inertia_kgm2: np.ndarray
    fall_lean_rad: np.ndarray
    push_height_m: np.ndarray
    chassis_half_width_m: np.ndarray  # the chassis's lower corners, from the contact line
    chassis_bottom_m: np.ndarray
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

        def col(values: Iterable[float]) -> np.ndarray:
            return np.array(list(values), dtype=float)

        return cls(
            pivot_inertia_kgm2=col(b.pivot_inertia_kgm2 for b in bikes),
            orbit_fraction=col(1.0 - b.body_inertia_com_kgm2 / b.pivot_inertia_kgm2 for b in bikes),
            body_com_height_m=col(b.body_com_height_m for b in bikes),
            gravity_moment_nm=col(b.gravity_moment_nm for b in bikes),
            wheel_spin_inertia_kgm2=col(b.wheel_spin_inertia_kgm2 for b in bikes),
            fall_lean_rad=col(math.radians(b.fall_lean_deg) for b in bikes),
            push_height_m=col(b.wheel_axle_height_m for b in bikes),
            chassis_half_width_m=col(0.5 * b.chassis_width_m for b in bikes),
            chassis_bottom_m=col(b.road_wheel_radius_m for b in bikes),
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
        return int(self.pivot_inertia_kgm2.shape[0])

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
    duty = np.minimum(np.maximum(pwm, 0), PWM_MAX) / PWM_MAX  # np.clip, without its wrapper
    ke_w = body.k_e_v_s_rad * rel_speed_rad_s
    drive_v = np.where(in1 > 0, body.supply_v, -body.supply_v) * duty
    current = np.where(in1 == in2, -duty * ke_w, drive_v - ke_w) / body.resistance_ohm
    current = np.where(duty > 0.0, current, 0.0)
    torque = body.k_t_nm_a * current - body.viscous_friction_nm_s_rad * rel_speed_rad_s
    return torque, current


NOISE_BLOCK = 4095  # sim/imu.py's generator call: this many standard normals at a time


class NormalStream:
    """Standard normals drawn as sim/imu.py's Gy80 draws them, handed out three at a time.

    The scalar IMU takes one (x, y, z) triple from its generator for every reading it
    latches (accelerometer, gyro and magnetometer alike) and draws them in blocks of
    ``NOISE_BLOCK`` when its block runs out. Drawn here from a generator in the same state,
    with the same calls, the triples are the same numbers in the same order; any other
    use of the generator between blocks (the boot's seed for the factory calibration)
    must then come at the same point.
    """

    def __init__(self, rng: np.random.Generator) -> None:
        self.rng = rng
        self._buf = np.empty((0, 3))
        self._i = 0

    def next3(self) -> np.ndarray:
        """The next triple, shape (3,)."""
        if self._i >= self._buf.shape[0]:
            self._buf = self.rng.standard_normal(NOISE_BLOCK).reshape(-1, 3)
            self._i = 0
        v: np.ndarray = self._buf[self._i]
        self._i += 1
        return v

    def take(self, count: int) -> np.ndarray:
        """The next ``count`` triples, shape (count, 3)."""
        return np.array([self.next3() for _ in range(count)]).reshape(count, 3)


class BatchImu:
    """The registers the brain reads, for N bikes: sim/imu.py's ADXL345 (x, y, z) and
    L3G4200D (x) as raw counts, with each bike's bias, scale error, white noise,
    rounding to whole counts and saturation, the same expressions as ``Gy80``.

    A reading's noise is a triple from a ``NormalStream`` (shape (3,), the same for every
    bike, as N scalar runs with one seed draw) or an array of shape (3, N).
    """

    def __init__(self, sensors: Sequence[SensorParams]) -> None:
        def col(values: Iterable[float]) -> np.ndarray:
            return np.array(list(values), dtype=float)

        chips = [chip_counts(s) for s in sensors]  # sim/imu.py: scale, bias, noise in counts
        self.a_scale = [col(c.accel_counts_per_m_s2[k] for c in chips) for k in range(3)]
        self.a_bias = [col(c.accel_bias[k] for c in chips) for k in range(3)]
        self.a_sd = col(c.accel_noise for c in chips)
        self.g_scale = col(c.gyro_counts_per_rad_s[0] for c in chips)
        self.g_bias = col(c.gyro_bias[0] for c in chips)
        self.g_sd = col(c.gyro_noise for c in chips)
        n = len(sensors)
        self.accel = (np.zeros(n), np.zeros(n), np.zeros(n))
        self.gyro_x = np.zeros(n)

    def sample_accel(self, world: BatchWorld, noise: np.ndarray) -> None:
        """The accelerometer latches a reading of each bike's motion now."""
        _, fy, fz = world.specific_force_m_s2()
        sc, bi, sd = self.a_scale, self.a_bias, self.a_sd
        x = np.round(bi[0] + sd * noise[0])
        y = np.round(fy * sc[1] + bi[1] + sd * noise[1])
        z = np.round(fz * sc[2] + bi[2] + sd * noise[2])
        self.accel = tuple(np.minimum(np.maximum(v, ACCEL_MIN), ACCEL_MAX) for v in (x, y, z))

    def sample_gyro(self, rate_rad_s: np.ndarray, noise: np.ndarray) -> None:
        """The gyro latches a reading of each frame's roll rate."""
        x = np.round(rate_rad_s * self.g_scale + self.g_bias + self.g_sd * noise[0])
        self.gyro_x = np.minimum(np.maximum(x, GYRO_MIN), GYRO_MAX)

    def still_gyro_x(self, noise: np.ndarray) -> np.ndarray:
        """Gyro x readings with the bike held still, one per noise triple: shape
        (len(noise), N) (the boot's gyro calibration)."""
        x = np.round(0.0 * self.g_scale + self.g_bias + self.g_sd * noise[:, :1])
        readings: np.ndarray = np.clip(x, GYRO_MIN, GYRO_MAX)
        return readings


class BatchWorld:
    """N bikes stepped together at the physics rate (see the module docstring)."""

    def __init__(self, body: BatchBody, physics: PhysicsParams, lean_deg: np.ndarray | float) -> None:
        self.body = body
        self.dt = 1.0 / physics.rate_hz
        self.push_steps = physics.push_steps
        n = body.n
        lean = np.broadcast_to(np.radians(np.asarray(lean_deg, dtype=float)), (n,)).copy()
        if not np.all(np.isfinite(lean)) or np.any(np.abs(lean) >= math.pi / 2):
            raise ValueError("lean_deg must be finite and within ±90°")
        self.lean_rad = lean
        self.lean_rate_rad_s = np.zeros(n)
        self.wheel_abs_speed_rad_s = np.zeros(n)
        self.wheel_angle_rad = np.zeros(n)
        self.lean_accel_rad_s2 = np.zeros(n)  # over the last step, as the accelerometer sees it
        self.fallen: np.ndarray = np.abs(lean) >= body.fall_lean_rad
        self._pins = (np.zeros(n), np.zeros(n), np.zeros(n))
        self.steps = 0
        self._push_force = np.zeros(n)
        self._push_steps_left = 0
        # Constants of the step, unpacked once.
        self._inv_jp = 1.0 / body.pivot_inertia_kgm2
        self._inv_iw = 1.0 / body.wheel_spin_inertia_kgm2
        # The joints' position error per unit length from the contact (see the module
        # docstring), and the share of it corrected each step.
        self._joint_error = (np.zeros(n), np.zeros(n))
        self._joint_coef = 1.0 - JOINT_ERROR_BIAS ** self.dt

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
        n = self.push_steps
        self._push_force = j / (n * self.dt)
        self._push_steps_left = n

    def specific_force_m_s2(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """What an ideal accelerometer on the board feels along its x, y, z (m/s²), as
        sim/imu.py's ``specific_force_m_s2``: the mount point's motion plus gravity,
        turned by the mounting offset, the lean's acceleration taken over the last step."""
        b = self.body
        h = b.imu_height_m
        th, w, acc = self.lean_rad, self.lean_rate_rad_s, self.lean_accel_rad_s2
        s, c = np.sin(th), np.cos(th)
        ax = h * (-c * acc + s * w * w)
        ay = h * (-s * acc - c * w * w) + G_M_S2
        psi = th + b.imu_offset_rad
        sp, cp = np.sin(psi), np.cos(psi)
        return (np.zeros_like(th), ax * cp + ay * sp, -ax * sp + ay * cp)

    def specific_force_g(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``specific_force_m_s2`` in g."""
        x, y, z = self.specific_force_m_s2()
        return (x, y / G_M_S2, z / G_M_S2)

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
        # The corner cannot touch before the fall angle less this (the joint's error
        # only lifts the frame), so the exact test runs only near it.
        fall_near = np.where(self.fallen, np.inf, b.fall_lean_rad - FALL_TEST_MARGIN_RAD)
        com_h = b.body_com_height_m
        g_dt = b.gravity_moment_nm * self._inv_jp * dt  # Δθ̇ per step per unit sin θ
        jp_dt = self._inv_jp * dt
        iw_dt = self._inv_iw * dt
        orbit = b.orbit_fraction
        coef = self._joint_coef
        orbit_k = orbit * (coef / dt)
        th, w, wa, phi = (self.lean_rad.copy(), self.lean_rate_rad_s.copy(),
                          self.wheel_abs_speed_rad_s.copy(), self.wheel_angle_rad.copy())
        ex, ey = self._joint_error
        s_old, c_old = np.sin(th), np.cos(th)
        w_old = w
        for _ in range(steps):
            rel = wa - w
            if BRIDGE_IS_AFFINE:
                tau = tau0 - slope * rel
            else:
                tau, _ = bridge_torque(in1, in2, pwm, rel, b)
            pushing = self._push_steps_left > 0
            if pushing:
                # On the frame's body: the force at the push point and its moment about
                # the frame's centre of mass (where the joint's error has it), both at
                # the start of the step.
                push_f = self._push_force * jp_dt
                com = b.body_com_height_m
                push = push_f * ((b.push_height_m - com) * c_old - com * ey)
                self._push_steps_left -= 1
            # Positions from the previous velocities (the centres of mass move along
            # their tangents: the joints' error grows by the chord's drift and decays by
            # the error correction), then velocities from the torques with gravity at the
            # new angle, the orbiting masses' momentum carried over by cos Δθ, and the
            # correction's change of velocity (see the module docstring).
            dth = w * dt
            th = th + dth
            phi += rel * dt
            sn, cn = np.sin(th), np.cos(th)
            dex = sn - s_old - dth * c_old - coef * ex
            dey = c_old - cn - dth * s_old - coef * ey
            ex = ex + dex
            ey = ey + dey
            cos_d = cn * c_old + sn * s_old
            w_old = w
            w = (w - orbit * (w * (1.0 - cos_d)) - orbit_k * (cn * dex + sn * dey)
                 + g_dt * sn - jp_dt * tau)
            if pushing:
                w = w + push + push_f * b.body_com_height_m * cn
            w = w * standing
            wa += iw_dt * tau
            s_old, c_old = sn, cn
            near = np.abs(th) >= fall_near
            if near.any():
                # The chassis's lower corner on the lean's side, where the joint's error
                # has lifted the frame (pymunk's body is there): down once it touches.
                corner = b.chassis_bottom_m * cn - b.chassis_half_width_m * np.abs(sn) + com_h * ey
                down = near & (corner <= 0.0)
                if down.any():
                    th = np.where(down, np.sign(th) * b.fall_lean_rad, th)
                    w = np.where(down, 0.0, w)
                    standing = np.where(down, 0.0, standing)
                    fall_near = np.where(down, np.inf, fall_near)
                    s_old, c_old = np.sin(th), np.cos(th)
        self._joint_error = (ex, ey)
        self.lean_accel_rad_s2 = (w - w_old) / dt
        self._pins = (in1, in2, pwm)
        self.lean_rate_rad_s, self.wheel_abs_speed_rad_s, self.wheel_angle_rad = w, wa, phi
        self.lean_rad = th
        self.fallen = standing == 0.0
        self.steps += steps


@dataclass(frozen=True, slots=True)
class BatchSample:
    """One read of the registers the batch brain reads, for N bikes (arrays of shape (N,)):
    the hardware interface's input side, as sim/imu.py's ``ImuSample`` for one bike."""

    accel: tuple[np.ndarray, np.ndarray, np.ndarray]  # ADXL345 x, y, z (counts)
    gyro_x: np.ndarray  # L3G4200D x (counts)
    encoder_count: np.ndarray  # the quadrature counter (counts)


@dataclass(frozen=True, slots=True)
class BatchState:
    """The bodies' true state, for metrics and tests (never for the brain)."""

    t_s: float
    lean_rad: np.ndarray
    lean_rate_rad_s: np.ndarray
    wheel_speed_rad_s: np.ndarray
    wheel_angle_rad: np.ndarray
    motor_current_a: np.ndarray
    fallen: np.ndarray


class BatchPlant:
    """N simulated robots behind the hardware interface: sim/plant.py's ``SimPlant`` for
    many bikes at once (see "The plant" in the module docstring).

    ``command`` the pins, ``advance`` the physics steps, ``read`` the registers as raw
    counts; ``still_gyro_samples`` for the boot's gyro calibration, ``push`` for a shove,
    and the true state (``state``, ``lean_rad`` ...) for metrics. ``ideal``: sensors with
    no errors (see the module docstring); ``rng`` is then not used and may be None.
    """

    def __init__(self, bikes: Sequence[BikeParams], motors: Sequence[MotorParams],
                 sensors: Sequence[SensorParams], physics: PhysicsParams,
                 rng: np.random.Generator | None, lean_deg: np.ndarray | float = 0.0,
                 ideal: bool = False) -> None:
        if not (len(bikes) == len(motors) == len(sensors)):
            raise ValueError("need one MotorParams and one SensorParams per BikeParams")
        self.world = BatchWorld(BatchBody.from_sections(bikes, motors), physics, lean_deg)
        self.n = self.world.body.n
        self.dt = self.world.dt
        self.ideal = ideal
        self.rng = rng
        self.imu = BatchImu(sensors)
        self._cpr = np.array([s.encoder.counts_per_rev for s in sensors], dtype=float)
        zeros = np.zeros(self.n)
        self._zeros = zeros
        self._pins = (zeros, zeros, zeros)
        if ideal:
            return
        if rng is None:
            raise ValueError("a plant with noisy sensors needs a random generator")
        rates = {(s.accel.odr_hz, s.gyro.odr_hz, s.mag.odr_hz) for s in sensors}
        if len(rates) != 1:
            raise ValueError("the bikes of one plant latch their sensors on one schedule: "
                             "give them the same sensor data rates")
        self._periods = [1.0 / f for f in rates.pop()]
        self._stream = NormalStream(rng)
        self._due = [0.0, 0.0, 0.0]
        self._latch_due(0.0)  # every sensor latches at t = 0, as the scalar plant's

    # -- the hardware interface ---------------------------------------------------------

    def command(self, in1: np.ndarray, in2: np.ndarray, pwm: np.ndarray) -> None:
        """Set each bike's L298 pins, held until the next command."""
        self._pins = (in1, in2, pwm)

    def advance(self, steps: int) -> None:
        """Run ``steps`` physics steps with the pins held, the sensors latching on their
        schedule within them (sim/plant.py's: after the first step at or past each due
        time, due times stepping by 1/ODR from t = 0)."""
        world = self.world
        in1, in2, pwm = self._pins
        if self.ideal:
            world.advance(steps, in1, in2, pwm)
            return
        dt = self.dt
        t0 = world.steps * dt
        due = min(self._due)
        done = 0
        for j in range(1, steps + 1):
            t = t0 + j * dt
            if t + 1e-12 >= due:
                world.advance(j - done, in1, in2, pwm)
                done = j
                due = self._latch_due(t)
        if done < steps:
            world.advance(steps - done, in1, in2, pwm)

    def _latch_due(self, t: float) -> float:
        """Latch every sensor due at ``t`` (accelerometer, gyro, magnetometer: one noise
        triple each, the magnetometer's unused), as sim/plant.py does; the next due time."""
        t += 1e-12
        due, periods, stream = self._due, self._periods, self._stream
        if t >= due[0]:
            self.imu.sample_accel(self.world, stream.next3())
            due[0] += periods[0]
        if t >= due[1]:
            self.imu.sample_gyro(self.world.lean_rate_rad_s, stream.next3())
            due[1] += periods[1]
        if t >= due[2]:
            stream.next3()
            due[2] += periods[2]
        return min(due)

    def read(self) -> BatchSample:
        """The registers as each Arduino would read them now. Ideal sensors read the
        motion now, in counts at the chips' nominal scale, unrounded."""
        w = self.world
        count = np.floor(w.wheel_angle_rad / (2.0 * math.pi) * self._cpr)
        if not self.ideal:
            imu = self.imu
            return BatchSample(imu.accel, imu.gyro_x, count)
        _, fy, fz = w.specific_force_m_s2()
        k = IDEAL_ACCEL_COUNTS_PER_M_S2
        return BatchSample((self._zeros, fy * k, fz * k),
                           w.lean_rate_rad_s * IDEAL_GYRO_COUNTS_PER_RAD_S, count)

    def still_gyro_samples(self, count: int) -> np.ndarray:
        """Gyro x readings with every bike held still by hand, shape (count, N) (the boot
        calibration's input). Time does not advance; the gyro's register is left holding
        the last of them, as sim/plant.py's is."""
        if self.ideal:
            return np.zeros((count, self.n))
        readings = self.imu.still_gyro_x(self._stream.take(count))
        if count > 0:
            self.imu.gyro_x = readings[-1]
        return readings

    def push(self, impulse_ns: np.ndarray | float) -> None:
        """A shove of ``impulse_ns`` N·s (one per bike, or one for all), positive to the
        left, at each bike's axle height."""
        self.world.push(impulse_ns)

    # -- the true state -----------------------------------------------------------------

    @property
    def t_s(self) -> float:
        return self.world.steps * self.dt

    @property
    def lean_rad(self) -> np.ndarray:
        return self.world.lean_rad

    @property
    def wheel_speed_rad_s(self) -> np.ndarray:
        return self.world.wheel_speed_rad_s

    @property
    def fallen(self) -> np.ndarray:
        return self.world.fallen

    @property
    def pushing(self) -> bool:
        return self.world.pushing

    @property
    def no_load_speed_rad_s(self) -> np.ndarray:
        """Each motor's no-load speed (rad/s), for the wheel's share of it."""
        return self.world.body.no_load_speed_rad_s

    def state(self) -> BatchState:
        """The true state, for metrics and tests."""
        w = self.world
        return BatchState(self.t_s, w.lean_rad, w.lean_rate_rad_s, w.wheel_speed_rad_s,
                          w.wheel_angle_rad, w.motor_current_a, w.fallen)

