"""The bike's body in the roll plane, simulated with pymunk.

Model
    Seen from behind, the robot is an inverted pendulum pivoting on the line through its
    two tyre contacts. Two rigid bodies:

    - the *frame* (chassis, motor, electronics, road wheels and ballast), pinned to the
      ground at the contact point (0, 0);
    - the *reaction wheel*, pinned to the frame at its axle height, free to spin.

    The motor puts +τ on the wheel and −τ on the frame every step. Gravity does the rest.
    Equations (docs/physics.md#pendulum): J_p·θ̈ = m·g·l·sin θ − τ, I_w·(θ̈ + φ̈) = τ.

Coordinates and signs
    x to the right, y up, seen from behind. Angles are counter-clockwise positive, so a
    positive lean tips the top to the left (−x). Positive motor torque spins the wheel
    counter-clockwise and pushes the frame clockwise, toward negative lean.

State (observations)
    | accessor               | meaning                                      | unit    |
    |------------------------|----------------------------------------------|---------|
    | lean_rad               | frame angle from vertical                    | rad     |
    | lean_rate_rad_s        | θ̇                                            | rad/s   |
    | wheel_speed_rad_s      | φ̇, wheel speed relative to the frame          | rad/s   |
    | wheel_abs_speed_rad_s  | θ̇ + φ̇, wheel speed in the world               | rad/s   |
    | wheel_angle_rad        | wheel angle relative to the frame            | rad     |
    | fallen                 | the chassis plate has touched the ground     | bool    |

Start and end
    Reset to any lean at rest. The bike has fallen once the chassis's lower corner touches
    the ground, at ``BikeParams.fall_lean_deg`` (33.7° by default); it then lies there.

Pushes
    A push is an impulse J (N·s) at height h, horizontal, positive to the left (+lean).
    It is applied as a constant force J/(n·dt) over the n steps nearest
    ``PhysicsParams.push_duration_s`` (5 ms by default: 5 steps at 1 kHz, 25 at 5 kHz), because
    an impulse applied between steps loses about 4% to the joint's correction. A duration,
    not a count of steps, so a push is the same shove at any physics rate.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import pymunk
from pymunk._chipmunk import lib as _cp

from sim.params import G_M_S2, BikeParams, PhysicsParams

GROUND = 1
CHASSIS = 2


class BikeWorld:
    """The pymunk space holding the frame and the reaction wheel."""

    def __init__(self, bike: BikeParams, physics: PhysicsParams, lean_deg: float = 0.0) -> None:
        self.bike = bike
        self.dt = 1.0 / physics.rate_hz
        self.push_steps = physics.push_steps
        self._build()
        self.reset(lean_deg)

    def _build(self) -> None:
        bike = self.bike
        space = pymunk.Space()
        space.gravity = (0.0, -G_M_S2)
        space.iterations = 30

        frame = pymunk.Body(bike.body_mass_kg, bike.body_inertia_com_kgm2)
        wheel = pymunk.Body(bike.wheel_mass_kg, bike.wheel_spin_inertia_kgm2)
        com = bike.body_com_height_m
        # Anchors in each body's own coordinates (a body's origin is its centre of mass).
        pivot = pymunk.PivotJoint(space.static_body, frame, (0.0, 0.0), (0.0, -com))
        axle = pymunk.PivotJoint(frame, wheel, (0.0, bike.wheel_axle_height_m - com), (0.0, 0.0))
        for joint in (pivot, axle):
            joint.collide_bodies = False

        half = 0.5 * bike.chassis_width_m
        bottom = bike.road_wheel_radius_m
        top = max(bike.wheel_axle_height_m + 0.02, bottom + 0.05)
        chassis = pymunk.Poly(
            frame, [(-half, bottom - com), (half, bottom - com), (half, top - com), (-half, top - com)]
        )
        chassis.collision_type = CHASSIS
        chassis.friction = 1.0
        chassis.elasticity = 0.0
        # Its own static body: the pivot joint stops the frame colliding with static_body.
        ground_body = pymunk.Body(body_type=pymunk.Body.STATIC)
        ground = pymunk.Segment(ground_body, (-2.0, 0.0), (2.0, 0.0), 0.0)
        ground.collision_type = GROUND
        ground.friction = 1.0
        ground.elasticity = 0.0
        space.add(frame, wheel, pivot, axle, chassis, ground_body, ground)
        space.on_collision(CHASSIS, GROUND, begin=self._on_ground)

        self.space = space
        self.frame = frame
        self.wheel = wheel
        # Raw chipmunk handles for the hot loop (see ``step_torque``).
        self._space_ptr = space._space
        self._frame_ptr = frame._body
        self._wheel_ptr = wheel._body
        self._com_height = com
        self._axle_height = bike.wheel_axle_height_m

    def _on_ground(self, arbiter: pymunk.Arbiter, space: pymunk.Space, data: object) -> None:
        self.fallen = True

    def reset(self, lean_deg: float = 0.0, lean_rate_rad_s: float = 0.0) -> None:
        """Put the bike at rest at ``lean_deg`` (wheel still), clearing pushes and falls."""
        if not math.isfinite(lean_deg) or abs(lean_deg) >= 90.0:
            raise ValueError(f"lean_deg must be finite and within ±90°, got {lean_deg}")
        theta = math.radians(lean_deg)
        self.frame.angle = theta
        self.frame.position = self._on_frame(self._com_height, theta)
        self.frame.velocity = self._velocity_on_frame(self._com_height, theta, lean_rate_rad_s)
        self.frame.angular_velocity = lean_rate_rad_s
        self.wheel.angle = theta
        self.wheel.position = self._on_frame(self._axle_height, theta)
        self.wheel.velocity = self._velocity_on_frame(self._axle_height, theta, lean_rate_rad_s)
        self.wheel.angular_velocity = lean_rate_rad_s
        self.space.reindex_shapes_for_body(self.frame)
        self.fallen = self.bike.fall_lean_deg <= abs(lean_deg)
        self._push_force = 0.0
        self._push_height = 0.0
        self._push_steps_left = 0
        self._pushed_ns = 0.0
        self.steps = 0

    def set_motion(self, lean_rad: float, lean_rate_rad_s: float, wheel_speed_rad_s: float,
                   wheel_angle_rad: float) -> None:
        """Place the bike in a given state (used to carry a state over a rebuild)."""
        self.reset(math.degrees(lean_rad), lean_rate_rad_s)
        self.wheel.angle = lean_rad + wheel_angle_rad
        self.wheel.angular_velocity = lean_rate_rad_s + wheel_speed_rad_s

    @staticmethod
    def _on_frame(height_m: float, theta: float) -> tuple[float, float]:
        return (-height_m * math.sin(theta), height_m * math.cos(theta))

    @staticmethod
    def _velocity_on_frame(height_m: float, theta: float, rate: float) -> tuple[float, float]:
        return (-height_m * math.cos(theta) * rate, -height_m * math.sin(theta) * rate)

    def push(self, impulse_ns: float, height_m: float) -> None:
        """Queue a horizontal impulse (N·s, positive to the left) at ``height_m`` on the frame."""
        if not (math.isfinite(impulse_ns) and math.isfinite(height_m)):
            raise ValueError("push impulse and height must be finite")
        n = self.push_steps
        self._push_force = impulse_ns / (n * self.dt)
        self._push_height = height_m
        self._push_steps_left = n

    def step(self, wheel_torque_nm: float) -> None:
        """Advance one physics step with this internal torque between frame and wheel."""
        self.wheel.torque += wheel_torque_nm
        self.frame.torque -= wheel_torque_nm
        if self._push_steps_left:
            theta = self.frame.angle
            point = self._on_frame(self._push_height, theta)
            self.frame.apply_force_at_world_point((-self._push_force, 0.0), point)
            self._push_steps_left -= 1
            self._pushed_ns += self._push_force * self.dt
        self.space.step(self.dt)

    def run_steps(self, torque_fn: Callable[[float], float], steps: int,
                  on_due: Callable[[float, float], float], due_s: float, t0_s: float) -> float:
        """The hot loop: ``steps`` physics steps with torque ``torque_fn(rel_speed)``.

        It calls chipmunk directly: the same calls pymunk's ``Body.torque`` setter and
        ``Space.step`` make, without their Python bookkeeping, which this space never needs
        (nothing is added or removed during a step). A push takes the ordinary path.
        Whenever simulated time reaches ``due_s``, ``on_due(t_s, accel_rad_s2)`` runs and
        returns the next due time. Returns the last step's torque.
        """
        get_w = _cp.cpBodyGetAngularVelocity
        set_t = _cp.cpBodySetTorque
        space_step = _cp.cpSpaceStep
        sp, fb, wb, dt = self._space_ptr, self._frame_ptr, self._wheel_ptr, self.dt
        n0 = self.steps
        torque = 0.0
        for k in range(1, steps + 1):
            rate = get_w(fb)
            torque = torque_fn(get_w(wb) - rate)
            if self._push_steps_left:
                self.step(torque)
            else:
                set_t(wb, torque)
                set_t(fb, -torque)
                space_step(sp, dt)
            t = t0_s + k * dt
            if t + 1e-12 >= due_s:
                due_s = on_due(t, (get_w(fb) - rate) / dt)
        self.steps = n0 + steps
        return torque

    def angle_and_rate(self) -> tuple[float, float]:
        """(θ, θ̇) read straight from chipmunk (the sensors' hot path)."""
        fb = self._frame_ptr
        return _cp.cpBodyGetAngle(fb), _cp.cpBodyGetAngularVelocity(fb)

    def take_pushed_ns(self) -> float:
        """Impulse delivered by pushes since the last call (N·s, positive to the left)."""
        pushed, self._pushed_ns = self._pushed_ns, 0.0
        return pushed

    @property
    def pushing(self) -> bool:
        """True while a push is still being delivered."""
        return self._push_steps_left > 0

    @property
    def push_force_n(self) -> float:
        """Force of the push being delivered now (positive to the left), 0 when none."""
        return self._push_force if self._push_steps_left else 0.0

    @property
    def lean_rad(self) -> float:
        """θ, the frame's lean from vertical (positive tips the top to the left)."""
        return self.frame.angle

    @property
    def lean_rate_rad_s(self) -> float:
        """θ̇, the frame's roll rate."""
        return self.frame.angular_velocity

    @property
    def wheel_speed_rad_s(self) -> float:
        """φ̇, the reaction wheel's speed relative to the frame."""
        return self.wheel.angular_velocity - self.frame.angular_velocity

    @property
    def wheel_abs_speed_rad_s(self) -> float:
        """θ̇ + φ̇, the reaction wheel's speed in the world."""
        return self.wheel.angular_velocity

    @property
    def wheel_angle_rad(self) -> float:
        """φ, the wheel's angle relative to the frame."""
        return self.wheel.angle - self.frame.angle

    def angular_momentum_nms(self) -> float:
        """Total angular momentum about the contact point (frame, wheel orbit and spin)."""
        total = 0.0
        for body in (self.frame, self.wheel):
            x, y = body.position
            vx, vy = body.velocity
            total += body.moment * body.angular_velocity + body.mass * (x * vy - y * vx)
        return total

    def energy_j(self) -> float:
        """Kinetic plus potential energy of both bodies."""
        total = 0.0
        for body in (self.frame, self.wheel):
            vx, vy = body.velocity
            total += 0.5 * body.mass * (vx * vx + vy * vy)
            total += 0.5 * body.moment * body.angular_velocity**2
            total += body.mass * G_M_S2 * body.position[1]
        return total
