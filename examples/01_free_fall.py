"""01 · Free fall: the bike with the motor off, three ways.

Drop the bike from 5° with the motor coasting and compare the time to reach 30° in the
pymunk world, in the reference ODE and from the energy integral. Then brake the motor
(IN1 = IN2, full duty) and see the fall slow: the shorted motor drags the wheel along.

Run:  PYTHONPATH=. python examples/01_free_fall.py
"""

from __future__ import annotations

import math

from sim.bike import BikeWorld
from sim.motor import MotorModel
from sim.params import BikeParams, MotorParams, PhysicsParams
from sim.reference import PlantParams, brake_torque, fall_time_s, simulate


def pymunk_fall_s(bike: BikeParams, motor: MotorParams, pins: tuple[int, int, int]) -> float:
    world = BikeWorld(bike, PhysicsParams(), lean_deg=5.0)
    model = MotorModel(motor)
    model.set_pins(*pins)
    target, prev, t = math.radians(30), world.lean_rad, 0.0
    while True:
        world.step(model.net_torque(world.wheel_speed_rad_s))
        t += world.dt
        if world.lean_rad >= target:  # interpolate the crossing inside the step
            return t - world.dt * (world.lean_rad - target) / (world.lean_rad - prev)
        prev = world.lean_rad


def reference_fall_s(bike: BikeParams | PlantParams, torque=None) -> float:
    def reach(t, x):
        return x[0] - math.radians(30)

    reach.terminal = True
    return float(simulate(bike, (math.radians(5), 0, 0), 3.0, torque, events=reach).t_events[0][0])


def main() -> None:
    bike, motor = BikeParams(), MotorParams()
    print(f"unstable pole λ = {bike.unstable_pole_rad_s:.2f} rad/s, "
          f"time constant {1 / bike.unstable_pole_rad_s * 1000:.0f} ms")
    energy = fall_time_s(bike, math.radians(5), math.radians(30))
    coast = pymunk_fall_s(bike, motor, (0, 0, 0))
    braked = pymunk_fall_s(bike, motor, (1, 1, 255))
    braked_ref = reference_fall_s(PlantParams.of(bike, motor), brake_torque(motor))
    print(f"coasting: energy integral {energy * 1000:.2f} ms, pymunk {coast * 1000:.2f} ms "
          f"({100 * (coast / energy - 1):+.2f}%)")
    print(f"braked:   reference ODE   {braked_ref * 1000:.2f} ms, pymunk {braked * 1000:.2f} ms "
          f"({100 * (braked / braked_ref - 1):+.2f}%)")


if __name__ == "__main__":
    main()
