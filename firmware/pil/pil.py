"""Processor in the loop: the firmware's own binary, on an emulated ATmega32U4, balancing the
simulated body.

    PilBike(params, seed, lean_deg)   a SimBike of a SimPlant and an AvrBrain (the binary
                                      as control/hw.py's Brain): boots the binary (held
                                      still for its gyro calibration), then step() runs one
                                      control period in lock-step
    run(bike, duration_s, pushes)     app.core.simbike.run, as for any SimBike
    AvrBrain (avr_brain.py)           the binary as a Brain: registers in, pins out, its
                                      TEL lines as the belief, its cycle budget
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

import importlib
import importlib.util
import sys
import time
from collections.abc import Callable
from pathlib import Path

from app.core.experiments import JIG_POSE
from app.core.params import LabParams
from app.core.simbike import SimBike
from app.robot import protocol as proto
from app.robot.table import robot_fields
from sim.plant import SimPlant


def _sibling(name: str):
    """firmware/pil/<name>.py: a module of this package, or loaded by path (firmware/ is
    not an installed package; tests and the command line load pil.py by its path)."""
    if __package__:
        return importlib.import_module(f"{__package__}.{name}")
    key = f"bikelab_pil_{name}"
    if key not in sys.modules:  # pragma: no cover - loaded by path
        spec = importlib.util.spec_from_file_location(key, Path(__file__).with_name(f"{name}.py"))
        module = importlib.util.module_from_spec(spec)
        sys.modules[key] = module
        spec.loader.exec_module(module)
    return sys.modules[key]


_board = _sibling("board")
_avr = _sibling("avr_brain")
Board, PilError, build, F_CPU = _board.Board, _board.PilError, _board.build, _board.F_CPU
AvrBrain, Budget = _avr.AvrBrain, _avr.Budget
RATE_HZ, PERIOD_CYCLES = _avr.RATE_HZ, _avr.PERIOD_CYCLES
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


class PilBike(SimBike):
    """The simulated body with the firmware's binary as its brain: a SimPlant and an
    ``AvrBrain``, stepped by SimBike in lock-step. The link, the boot and the holds by
    hand are here; ``calibration`` is the nominal one (the firmware keeps its own)."""

    def __init__(self, params: LabParams | None = None, seed: int = 0, lean_deg: float = 0.0,
                 eeprom: bytes | None = None, telemetry_hz: float = 100.0,
                 elf: Path | None = None, keep_raw: bool = False) -> None:
        import numpy as np

        p = params or LabParams()
        if p.physics.rate_hz % RATE_HZ:
            raise PilError(f"physics.rate_hz must be a multiple of the firmware's {RATE_HZ} Hz")
        rng = np.random.default_rng(seed)
        plant = SimPlant(p.bike, p.motor, p.sensors, p.physics, rng, lean_deg)
        built_elf, lib = build()
        self.elf = Path(elf or built_elf)
        board = Board(self.elf, lib, eeprom=b"\xff" * _board.EEPROM_SIZE)
        super().__init__(plant, AvrBrain(board, keep_raw), p, seed=seed, rng=rng)
        self.avr: AvrBrain = self.brain  # type: ignore[assignment]
        self.lean0_deg = lean_deg
        self._wall = 0.0
        self._sim = 0.0
        self.released = False
        self.held_s = 0.0
        settings = firmware_assignments(p)
        if eeprom is None:
            eeprom = provisioned_eeprom(p, seed, settings)
            settings = []
        board.set_eeprom(eeprom)
        self.boot()
        for name, text in settings:
            self.request("SET", name, text, held=True)
        if telemetry_hz:
            self.request("TEL", telemetry_hz, held=True)
        self.release()

    @property
    def dt_control(self) -> float:
        return 1.0 / RATE_HZ  # the firmware's own period

    @property
    def steps_per_control(self) -> int:
        return self.params.physics.rate_hz // RATE_HZ

    # what the AVR brain holds, under the names a PilBike has always had
    board = property(lambda self: self.avr.board)
    tel = property(lambda self: self.avr.tel)
    events = property(lambda self: self.avr.events)
    replies = property(lambda self: self.avr.replies)
    budget = property(lambda self: self.avr.budget)
    ready_banners = property(lambda self: self.avr.ready_banners)

    # --- the link -------------------------------------------------------------------------

    def send(self, verb: str, *args: object) -> int:
        """Queue a line for the firmware; its sequence number."""
        return self.avr.send(verb, *args)

    def take_raw(self) -> bytes:
        """The bytes the firmware sent since the last call (with keep_raw)."""
        return self.avr.take_raw()

    def request(self, verb: str, *args: object, timeout_s: float = 2.0,
                held: bool | None = None) -> list[proto.Frame]:
        """Send a line and run until the firmware answers it (ACK/NAK/VAL/END…, same seq)."""
        seq = self.send(verb, *args)
        replies = self.avr.replies
        start = len(replies)
        limit = round(timeout_s * 1000)
        final = {"ACK", "NAK", "VAL", "END", "READY", "STAT"}
        for _ in range(limit):
            self._tick(held=not self.released if held is None else held)
            got = [f for f in replies[start:] if f.seq == seq and f.verb in final]
            if got:
                return [f for f in replies[start:] if f.seq == seq]
        raise PilError(f"no answer to {verb} within {timeout_s} s")

    # --- time -----------------------------------------------------------------------------

    def _tick(self, held: bool) -> None:
        """One physics step of lock-step (or, with the bike held, of the board alone)."""
        plant = self.plant
        dt = plant.dt
        if held:
            self.held_s += dt
            plant.hold_still(dt, self.lean0_deg)
            self.avr.tick(plant.read(), dt)
        else:
            c = self.avr.update(plant.read(), dt)
            plant.command(c.in1, c.in2, c.pwm)
            plant.advance(1)

    def boot(self) -> None:
        """From power-on to READY with the bike held still; the body released after."""
        self.held_s = 0.0
        self.released = False
        banners = self.avr.ready_banners
        for _ in range(round(BOOT_LIMIT_S * 1000)):
            self._tick(held=True)
            if self.avr.ready_banners > banners:
                break
        else:
            raise PilError(f"no READY within {BOOT_LIMIT_S} s of emulated boot")
        self.boot_s = self.held_s
        ready = [f for f in self.avr.replies if f.verb == "READY"][-1]
        fields = dict(a.split("=", 1) for a in ready.args if "=" in a)
        if "proto" in fields:  # the version handshake the host makes before anything else
            answer = self.request("HELLO", fields["proto"], held=True)[-1]
            if answer.verb != "READY":
                raise PilError(f"HELLO {fields['proto']}: {answer.body()}")

    def release(self) -> None:
        """Let go of the bike: lock-step from here, the brain's clock at the body's."""
        self.avr.budget = Budget()
        self.board.clear_work()  # what boot and the setup lines cost is not a period's
        self.avr.t_s = self.plant.t_s
        self.released = True

    def power_cycle(self, release: bool = True) -> None:
        """Reset the AVR (the EEPROM keeps its bytes) and boot again, held still."""
        self.board.power_cycle()
        self.avr.restart_link()
        self.boot()
        if release:
            self.release()

    def hold(self, ms: int) -> list:
        """The bike held still by hand (at lean0_deg) while the board runs ``ms`` ms; the
        bridge pins at the end of each ms."""
        out = []
        for _ in range(ms):
            self._tick(held=True)
            out.append(self.board.pins())
        return out

    def jig(self, position: str, samples_s: float = 0.6) -> list[proto.Frame]:
        """The board held in one of the six jig positions while CAL ACC averages."""
        axis, angle = JIG_POSE[position]
        plant = self.plant
        seq = self.send("CAL", "ACC", position)
        replies = self.avr.replies
        start = len(replies)
        for ms in range(round(samples_s * 1000) + 2000):
            if ms % 5 == 0:
                plant.imu.at_rest(angle, axis)
            self.avr.tick(plant.read(), plant.dt)
            done = [f for f in replies[start:] if f.seq == seq and f.verb in ("ACK", "NAK")]
            if done:
                return done
        raise PilError(f"no answer to CAL ACC {position}")

    # --- stepped as a SimBike -------------------------------------------------------------

    def step(self) -> None:
        """One control period (5 ms) of lock-step."""
        t0 = time.perf_counter()
        super().step()
        self._wall += time.perf_counter() - t0
        self._sim += self.dt_control

    @property
    def speed(self) -> float:
        """Simulated seconds per wall second, over the steps so far."""
        return self._sim / self._wall if self._wall else 0.0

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
