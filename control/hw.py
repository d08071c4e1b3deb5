"""The hardware interface: what crosses between the robot's body and its brain.

Into the brain go raw register counts, exactly as the Arduino reads them off the I²C bus
and the encoder counter. Out of the brain come the three L298 inputs the Arduino writes:
IN1, IN2 (digitalWrite, 0 or 1) and the 8-bit PWM duty on EN (analogWrite, 0–255).

The brain never sees the true lean; it sees only these numbers.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

# The datasheet scales the firmware assumes (docs/physics.md#imu). A real chip, and the
# simulated one, is off from them by its own scale error: the accelerometer's is measured
# by calibration (control/calibration.py), the others' are not.
ASSUMED_ACCEL_LSB_PER_G = 256.0  # ADXL345, full resolution
ASSUMED_GYRO_DPS_PER_LSB = 0.00875  # L3G4200D at ±250 dps
ASSUMED_MAG_LSB_PER_GAUSS = 1090.0  # HMC5883L at ±1.3 Ga
PWM_MAX = 255


class RawSample(Protocol):
    """One read of every sensor, in raw counts.

    | field           | meaning                                   | unit, range             |
    |-----------------|-------------------------------------------|-------------------------|
    | accel           | ADXL345 DATAX0..DATAZ1, (x, y, z)         | counts, −512..511       |
    | gyro            | L3G4200D OUT_X..OUT_Z, (x, y, z)          | counts, −32768..32767   |
    | mag             | HMC5883L registers in chip order (x, z, y)| counts, −2048..2047, −4096 = overflow |
    | encoder_count   | wheel encoder, relative to the frame      | counts, wraps as int32  |

    Board axes: x along the roll axis (pointing to the rear), y across the frame, z up the
    frame. A lean that is positive turns the board positively about x.

    The brain only reads a sample, so every member is read-only: a frozen record (sim/imu.py's
    ``ImuSample``) is one.
    """

    @property
    def accel(self) -> tuple[int, int, int]: ...
    @property
    def gyro(self) -> tuple[int, int, int]: ...
    @property
    def mag(self) -> tuple[int, int, int]: ...
    @property
    def encoder_count(self) -> int: ...


@dataclass(frozen=True, slots=True)
class BridgeCommand:
    """The L298 inputs for one control period, as the Arduino writes them.

    | in1 | in2 | pwm > 0 | result (the design document's S1–S4 table)          |
    |-----|-----|---------|-----------------------------------------------------|
    | 1   | 0   | yes     | S1+S4 closed: motor drives forward (positive torque) |
    | 0   | 1   | yes     | S2+S3 closed: motor drives in reverse                |
    | 0   | 0   | yes     | S2+S4 closed: terminals shorted, brake               |
    | 1   | 1   | yes     | S1+S3 closed: terminals shorted, brake               |
    | any | any | 0       | all open: free-run (coast)                           |
    """

    in1: int = 0
    in2: int = 0
    pwm: int = 0

    def __post_init__(self) -> None:
        if self.in1 not in (0, 1) or self.in2 not in (0, 1):
            raise ValueError(f"IN1/IN2 must be 0 or 1, got {self.in1}, {self.in2}")
        if not 0 <= self.pwm <= PWM_MAX or int(self.pwm) != self.pwm:
            raise ValueError(f"PWM duty must be an integer 0..{PWM_MAX}, got {self.pwm}")

    @property
    def switches(self) -> tuple[int, int, int, int]:
        """S1..S4 of the document's table (1 = closed) while EN is high."""
        en = 1 if self.pwm > 0 else 0
        return (self.in1 & en, (1 - self.in1) & en, self.in2 & en, (1 - self.in2) & en)

    @property
    def mode(self) -> str:
        """'forward', 'reverse', 'brake' or 'coast'."""
        if self.pwm == 0:
            return "coast"
        if self.in1 == self.in2:
            return "brake"
        return "forward" if self.in1 else "reverse"


COAST = BridgeCommand(0, 0, 0)


class Brain(Protocol):
    """What steps a robot's brain: raw counts and dt in, the L298's pins out, plus the
    belief a telemetry row records.

    ``control.brain.Brain`` is one (the Python brain, updated once per control period);
    the firmware's binary on an emulated processor is another (firmware/pil), which runs
    its own clock: ``lockstep`` is True for such a brain, and it is then updated every
    physics step, with ``dt`` the physics step, and paces its control period itself.

    | member             | meaning                                               | unit   |
    |--------------------|-------------------------------------------------------|--------|
    | update(sample, dt) | one pass of the loop: the pins to hold until the next  | —      |
    | lean_rad           | the estimated lean                                     | rad    |
    | gravity_lean_rad   | the lean the accelerometer alone gives (NaN: unknown)  | rad    |
    | wheel_speed_rad_s  | the encoder's wheel speed, relative to the frame       | rad/s  |
    | torque_demand_nm   | what the controller asked for                          | N·m    |
    | current_limited    | the current bound cut the torque (NaN: not reported)   | bool   |
    | armed              | the safety lets the motor run                          | bool   |
    | watchdog           | a link watchdog holds the wheel stopped                | bool   |
    """

    lockstep: bool
    lean_rad: float
    gravity_lean_rad: float
    wheel_speed_rad_s: float
    armed: bool

    def update(self, sample: RawSample, dt: float) -> BridgeCommand: ...

    @property
    def torque_demand_nm(self) -> float: ...

    @property
    def current_limited(self) -> bool | float: ...

    @property
    def watchdog(self) -> bool: ...
