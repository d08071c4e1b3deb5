"""Processor in the loop: the firmware's own binary, on an emulated ATmega32U4, balancing the
simulated body.

    PilBike(params, seed, lean_deg)   boots the binary (held still for its gyro calibration),
                                      then step() runs one control period in lock-step
    run(bike, duration_s, pushes)     app.core.simbike.run works on a PilBike unchanged
    serve(url, ...)                   the emulated robot on a pty or TCP port, paced in real
                                      time, for `bikelab serve` (or any host) to connect to

Lock-step: for each physics step (1 ms at physics.rate_hz = 1000) the AVR runs F_CPU/rate
cycles (16,000), with the encoder's edges for the wheel's motion spread over them; then the
plant steps with the IN1/IN2 levels and the ENA duty read from the AVR's port and Timer1
registers; then each sensor that latched a new sample gets it in its data registers (the
firmware reads them over TWI in its next period). The plant's noise comes from the seed,
and the emulator is deterministic, so a seed reproduces a run exactly.

Boot: the binary measures its gyro bias for estimator.gyro_calibration_s while the bike is
held still, then sends READY; the body is released at t = 0, as SimBike starts after its
boot calibration. The accelerometer calibration is the one a maker does once: the six
positions of the jig over the protocol (CAL ACC x_up … z_down, CAL ACC DONE), then SAVE.
A PilBike with no EEPROM image of its own does that first on a blank EEPROM, then power-
cycles the board, so the run starts from what the robot's EEPROM would hold.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from app.core.experiments import JIG_POSE
from app.core.params import LabParams
from app.core.row import Row
from app.robot import protocol as proto
from app.robot.table import robot_fields
from sim.imu import encoder_count
from sim.plant import SimPlant

try:  # imported as a package module or from its own folder
    from . import board as _board
except ImportError:  # pragma: no cover - loaded by path
    import importlib.util
    import sys

    _spec = importlib.util.spec_from_file_location(
        "bikelab_pil_board", Path(__file__).with_name("board.py"))
    _board = importlib.util.module_from_spec(_spec)
    sys.modules["bikelab_pil_board"] = _board
    _spec.loader.exec_module(_board)

Board, PilError, build, F_CPU = _board.Board, _board.PilError, _board.build, _board.F_CPU
RATE_HZ = 200
PERIOD_CYCLES = F_CPU // RATE_HZ  # 80,000: one 5 ms control period
BOOT_LIMIT_S = 15.0


def firmware_assignments(params: LabParams) -> list[tuple[str, str]]:
    """The robot's parameters whose value in ``params`` differs from the firmware's default,
    as (name, wire text) for SET."""
    defaults = LabParams()
    out = []
    for f in robot_fields():
        value = _leaf(params, f.name)
        if value == _leaf(defaults, f.name):
            continue
        if f.kind == "choice":
            if value not in f.choices:
                raise PilError(f"the firmware has no {f.name} {value!r} "
                               f"(it runs {', '.join(f.choices)})")
            out.append((f.name, str(value)))
        else:
            out.append((f.name, proto.fmt_num(value)))
    return out


def _leaf(params, dotted: str):
    obj = params
    for part in dotted.split("."):
        obj = getattr(obj, part)
    return obj


@dataclass
class Telemetry:
    """The firmware's latest TEL line: what it estimates and decides."""

    lean_deg: float = 0.0
    rate_deg_s: float = 0.0
    wheel_rad_s: float = 0.0
    torque_nm: float = 0.0
    armed: bool = True
    mode: str = "tune"


@dataclass
class Budget:
    """Cycles the firmware spent per control period, from the emulator's cycle counter."""

    control: list[int] = field(default_factory=list)  # sensor read .. next poll of the link
    protocol: list[int] = field(default_factory=list)  # host lines handled in that period
    link: list[int] = field(default_factory=list)  # of both, in the USART's driver

    def total(self) -> list[int]:
        return [c + p for c, p in zip(self.control, self.protocol, strict=True)]

    def summary(self) -> dict:
        tot = self.total()
        if not tot:
            return {"periods": 0}
        order = sorted(range(len(tot)), key=tot.__getitem__)
        med, worst = order[len(order) // 2], order[-1]
        ctl = sorted(self.control)
        without = sorted(t - k for t, k in zip(tot, self.link, strict=True))
        return {
            "periods": len(tot),
            "period_cycles": PERIOD_CYCLES,
            "median_cycles": tot[med],
            "max_cycles": tot[worst],
            "median_pct": round(100.0 * tot[med] / PERIOD_CYCLES, 2),
            "max_pct": round(100.0 * tot[worst] / PERIOD_CYCLES, 2),
            "control_median_cycles": ctl[len(ctl) // 2],
            "control_max_cycles": ctl[-1],
            "protocol_max_cycles": max(self.protocol),
            "link_driver_max_cycles": max(self.link),
            "without_link_driver_max_cycles": without[-1],
        }


class PilBike:
    """The simulated body with the firmware's binary as its brain, in lock-step."""

    def __init__(self, params: LabParams | None = None, seed: int = 0, lean_deg: float = 0.0,
                 eeprom: bytes | None = None, telemetry_hz: float = 100.0,
                 elf: Path | None = None, keep_raw: bool = False) -> None:
        import numpy as np

        self.params = p = params or LabParams()
        if p.physics.rate_hz % RATE_HZ:
            raise PilError(f"physics.rate_hz must be a multiple of the firmware's {RATE_HZ} Hz")
        self.seed = seed
        self.rng = np.random.default_rng(seed)
        self.plant = SimPlant(p.bike, p.motor, p.sensors, p.physics, self.rng, lean_deg)
        self.lean0_deg = lean_deg
        self.dt_control = 1.0 / RATE_HZ
        self.steps_per_control = p.physics.rate_hz // RATE_HZ
        self.cycles_per_step = F_CPU // p.physics.rate_hz
        built_elf, lib = build()
        self.elf = Path(elf or built_elf)
        self.board = Board(self.elf, lib, eeprom=b"\xff" * _board.EEPROM_SIZE)
        self.tel = Telemetry()
        self.events: list[tuple[float, str]] = []  # (plant time, EVT text)
        self.replies: list[proto.Frame] = []  # every other line the firmware sent
        self.budget = Budget()
        self.parser = proto.LineParser()
        self.ready_banners = 0
        self.keep_raw = keep_raw  # keep the bytes as sent, for a link (take_raw)
        self._raw = bytearray()
        self._seq = 0
        self._wall = 0.0
        self._sim = 0.0
        self._cpr = p.sensors.encoder.counts_per_rev
        self._last = (None, None, None)
        self.released = False
        self.held_s = 0.0
        settings = firmware_assignments(p)
        if eeprom is None:
            eeprom = provisioned_eeprom(p, seed, settings)
            settings = []
        self.board.set_eeprom(eeprom)
        self.boot()
        for name, text in settings:
            self.request("SET", name, text, held=True)
        if telemetry_hz:
            self.request("TEL", telemetry_hz, held=True)
        self.release()

    # --- the link -------------------------------------------------------------------------

    def send(self, verb: str, *args: object) -> int:
        """Queue a line for the firmware; its sequence number."""
        self._seq = (self._seq % 0xFFFF) + 1
        self.board.write(proto.encode(verb, self._seq, *args))
        return self._seq

    def request(self, verb: str, *args: object, timeout_s: float = 2.0,
                held: bool | None = None) -> list[proto.Frame]:
        """Send a line and run until the firmware answers it (ACK/NAK/VAL/END…, same seq)."""
        seq = self.send(verb, *args)
        start = len(self.replies)
        limit = round(timeout_s * 1000)
        final = {"ACK", "NAK", "VAL", "END", "READY", "STAT"}
        for _ in range(limit):
            self._tick_ms(held=not self.released if held is None else held)
            got = [f for f in self.replies[start:] if f.seq == seq and f.verb in final]
            if got:
                return [f for f in self.replies[start:] if f.seq == seq]
        raise PilError(f"no answer to {verb} within {timeout_s} s")

    def _take_output(self) -> None:
        data = self.board.read()
        if not data:
            return
        if self.keep_raw:
            self._raw += data
        for frame in self.parser.feed(data):
            if frame.verb == "TEL":
                a = frame.args
                try:
                    self.tel = Telemetry(float(a[1]), float(a[2]), float(a[3]), float(a[4]),
                                         a[8] == "1", a[9])
                except (IndexError, ValueError):
                    pass
            elif frame.verb == "EVT":
                self.events.append((self.plant.t_s, " ".join(frame.args)))
            elif frame.verb == "RAW":
                pass
            else:
                if frame.verb == "READY":
                    self.ready_banners += 1
                self.replies.append(frame)

    def take_raw(self) -> bytes:
        """The bytes the firmware sent since the last call (with keep_raw)."""
        out = bytes(self._raw)
        self._raw.clear()
        return out

    # --- time -----------------------------------------------------------------------------

    def _tick_ms(self, held: bool) -> None:
        """One physics step of lock-step (or, with the bike held, of the board alone)."""
        plant = self.plant
        board = self.board
        board.step(self.cycles_per_step, encoder_count(plant.world.wheel_angle_rad, self._cpr))
        if held:
            self.held_s += plant.dt
            self._hold_sensors()
        else:
            pins = board.pins()
            plant.command(pins.in1, pins.in2, pins.pwm)
            plant.advance(1)
        self._feed_sensors()
        self._take_output()
        work = board.work()
        if work:
            self.budget.control.extend(w for w, _, _ in work)
            self.budget.protocol.extend(p for _, p, _ in work)
            self.budget.link.extend(k for _, _, k in work)

    def _hold_sensors(self) -> None:
        """The bike held still by hand: each chip latches at its own rate."""
        imu = self.plant.imu
        t = self.held_s
        lean = math.radians(self.lean0_deg)
        if t + 1e-9 >= self._held_next[0]:
            imu.sample_accel(lean, 0.0, 0.0)
            self._held_next[0] += imu.accel_period_s
        if t + 1e-9 >= self._held_next[1]:
            imu.sample_gyro(0.0)
            self._held_next[1] += imu.gyro_period_s
        if t + 1e-9 >= self._held_next[2]:
            imu.sample_mag(lean, 0.0)
            self._held_next[2] += imu.mag_period_s

    def _feed_sensors(self) -> None:
        imu = self.plant.imu
        a, g, m = self._last
        if imu.accel is not a:
            self.board.accel(*imu.accel)
        if imu.gyro is not g:
            self.board.gyro(*imu.gyro)
        if imu.mag is not m:
            self.board.mag(*imu.mag)
        self._last = (imu.accel, imu.gyro, imu.mag)

    def boot(self) -> None:
        """From power-on to READY with the bike held still; the body released after."""
        self._held_next = [0.0, 0.0, 0.0]
        self.held_s = 0.0
        self.released = False
        banners = self.ready_banners
        for _ in range(round(BOOT_LIMIT_S * 1000)):
            self._tick_ms(held=True)
            if self.ready_banners > banners:
                break
        else:
            raise PilError(f"no READY within {BOOT_LIMIT_S} s of emulated boot")
        self.boot_s = self.held_s
        ready = [f for f in self.replies if f.verb == "READY"][-1]
        fields = dict(a.split("=", 1) for a in ready.args if "=" in a)
        if "proto" in fields:  # the version handshake the host makes before anything else
            answer = self.request("HELLO", fields["proto"], held=True)[-1]
            if answer.verb != "READY":
                raise PilError(f"HELLO {fields['proto']}: {answer.body()}")

    def release(self) -> None:
        """Let go of the bike: lock-step from here, the body's time from 0."""
        self.budget = Budget()
        self.board.clear_work()  # what boot and the setup lines cost is not a period's
        self.released = True

    def power_cycle(self, release: bool = True) -> None:
        """Reset the AVR (the EEPROM keeps its bytes) and boot again, held still."""
        self.board.power_cycle()
        self.parser = proto.LineParser()
        self._seq = 0
        self._last = (None, None, None)
        self.boot()
        if release:
            self.release()

    def hold(self, ms: int) -> list:
        """The bike held still by hand (at lean0_deg) while the board runs ``ms`` ms; the
        bridge pins at the end of each ms."""
        out = []
        for _ in range(ms):
            self._tick_ms(held=True)
            out.append(self.board.pins())
        return out

    def jig(self, position: str, samples_s: float = 0.6) -> list[proto.Frame]:
        """The board held in one of the six jig positions while CAL ACC averages."""
        axis, angle = JIG_POSE[position]
        imu = self.plant.imu
        seq = self.send("CAL", "ACC", position)
        start = len(self.replies)
        for ms in range(round(samples_s * 1000) + 2000):
            if ms % 5 == 0:
                imu.at_rest(angle, axis)
            self.board.step(self.cycles_per_step, self.board.encoder)
            self._feed_sensors()
            self._take_output()
            done = [f for f in self.replies[start:] if f.seq == seq and f.verb in ("ACK", "NAK")]
            if done:
                return done
        raise PilError(f"no answer to CAL ACC {position}")

    # --- the SimBike interface ------------------------------------------------------------

    def step(self) -> None:
        """One control period (5 ms) of lock-step."""
        t0 = time.perf_counter()
        for _ in range(self.steps_per_control):
            self._tick_ms(held=False)
        self._wall += time.perf_counter() - t0
        self._sim += self.dt_control

    @property
    def speed(self) -> float:
        """Simulated seconds per wall second, over the steps so far."""
        return self._sim / self._wall if self._wall else 0.0

    def row(self) -> Row:
        """The period just run: the body's truth beside what the firmware reported (its
        latest TEL line: lean, wheel speed, torque, armed). The gravity-only lean is not
        on the wire (NaN)."""
        s = self.plant.state()
        t = self.tel
        push_n = self.plant.world.take_pushed_ns() / self.dt_control
        deg = 180.0 / math.pi
        return Row(
            t_s=s.t_s, lean_deg=s.lean_rad * deg, lean_est_deg=t.lean_deg,
            gravity_lean_deg=math.nan, lean_rate_deg_s=s.lean_rate_rad_s * deg,
            wheel_speed_rad_s=s.wheel_speed_rad_s, wheel_speed_est_rad_s=t.wheel_rad_s,
            wheel_angle_rad=s.wheel_angle_rad, pwm_duty=s.pwm, in1=s.in1, in2=s.in2,
            motor_current_a=s.motor_current_a, motor_torque_nm=s.motor_torque_nm,
            torque_demand_nm=t.torque_nm, current_limited=int(s.current_limited),
            push_force_n=push_n, armed=int(t.armed), fallen=int(s.fallen),
            watchdog=int(any(e.endswith("WDT") for _, e in self.events[-1:])),
        )

    def close(self) -> None:
        self.board.close()


_provisioned: dict[tuple, bytes] = {}


def provisioned_eeprom(params: LabParams, seed: int,
                       settings: list[tuple[str, str]]) -> bytes:
    """The EEPROM a maker leaves after building this robot: the six-position accelerometer
    calibration in the jig and the parameters set, saved (cached per body, seed and
    settings within the process)."""
    key = (params.sensors.model_dump_json(), params.bike.imu_offset_deg, seed, tuple(settings))
    if key in _provisioned:
        return _provisioned[key]
    bike = PilBike(params, seed=seed + 7919, eeprom=b"\xff" * _board.EEPROM_SIZE, telemetry_hz=0)
    try:
        bike.request("MODE", "stop", held=True)
        for pos in JIG_POSE:
            ans = bike.jig(pos)
            if ans[-1].verb != "ACK":
                raise PilError(f"CAL ACC {pos}: {ans[-1].body()}")
        done = bike.request("CAL", "ACC", "DONE", held=True)
        if done[-1].verb != "ACK":
            raise PilError(f"CAL ACC DONE: {done[-1].body()}")
        for name, text in settings:
            ans = bike.request("SET", name, text, held=True)
            if ans[-1].verb != "ACK":
                raise PilError(f"SET {name} {text}: {ans[-1].body()}")
        bike.request("SAVE", held=True)
        image = bike.board.eeprom()
    finally:
        bike.close()
    _provisioned[key] = image
    return image


def real_time(bike: PilBike, on_period: Callable[[], bool]) -> None:
    """Step ``bike`` one control period at a time, paced to the wall clock, until
    ``on_period`` returns False."""
    next_t = time.monotonic()
    while on_period():
        bike.step()
        next_t += bike.dt_control
        delay = next_t - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        elif delay < -0.5:  # too far behind (a loaded machine): do not try to catch up
            next_t = time.monotonic()
