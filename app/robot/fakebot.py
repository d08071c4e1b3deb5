"""fakebot: the simulated robot behind the exact serial protocol.

A class without hardware rehearses the whole workflow on it, and the tests use it. It is
the firmware's behaviour (docs/protocol.md) wrapped around a simulated body and the same
brain (app.core.simbike's SimPlant and control.brain.Brain):

- READY after reset, with the firmware and schema version and a boot id;
- every write answered with the value in force (ACK) or a refusal with bounds (NAK);
- gains in RAM, persisted only by SAVE (to an in-memory or file-backed "EEPROM");
- tune mode (the robot runs its own brain), passthrough (raw counts up, pins down every
  loop, a heartbeat watchdog stops the wheel) and stop;
- the tilt cutoff with hysteresis in every mode, and the output clamp on host commands.

Transports: a pseudo-terminal (its slave path is printed) or a TCP port, usable as
``socket://127.0.0.1:PORT`` by pyserial's ``serial_for_url``. A new TCP connection resets
the robot, as opening the port resets many Arduinos.

Faults on request: dropped lines, corrupted bytes, duplicated or delayed replies, and a
silent reset (no READY), from flags, from ``FakeBot.faults`` or SIGUSR1.
"""

from __future__ import annotations

import argparse
import contextlib
import errno
import json
import math
import os
import random
import select
import signal
import socket
import sys
import threading
import time
import tty
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from app.core.params import LabParams, ParamError, apply_patch, unflatten, with_assignments
from app.core.simbike import boot_calibration, brain_config
from app.robot import protocol as proto
from app.robot.table import FIRMWARE_RATE_HZ, RobotField, robot_fields, schema_id
from control.brain import Brain
from control.calibration import POSITIONS, Calibration, accel_six_position
from control.hw import BridgeCommand
from sim.params import G_M_S2
from sim.plant import SimPlant

FIRMWARE_VERSION = "0.1.0"
TEL_MAX_HZ = 100
RESTAND_AFTER_S = 2.0


@dataclass
class Faults:
    """What to break, and how often (probabilities per line)."""

    drop_rx: float = 0.0  # lines from the host lost before the robot sees them
    drop_tx: float = 0.0  # lines from the robot lost on the way
    corrupt_rx: float = 0.0  # one bit flipped in a line from the host
    corrupt_tx: float = 0.0  # one bit flipped in a line from the robot
    duplicate_tx: float = 0.0  # a reply sent twice
    delay_tx_s: float = 0.0  # replies held back this long (they arrive late)
    seed: int = 0


def _f32(x: float) -> float:
    return proto.quantize(x)


@dataclass
class Counters:
    rx: int = 0
    crc: int = 0
    long: int = 0
    bad: int = 0
    nak: int = 0
    wdt: int = 0
    cut: int = 0
    txdrop: int = 0


class Robot:
    """The firmware's behaviour on a simulated body: frames in, frames out, one loop a tick.

    Not thread-safe: one thread calls ``receive`` and ``tick``.
    """

    def __init__(
        self, body: LabParams, seed: int = 0, lean_deg: float = 0.0,
        eeprom_path: Path | None = None, boot_s: float = 0.3,
    ) -> None:
        self.body = body.model_copy(update={
            "controller": body.controller.model_copy(update={"rate_hz": FIRMWARE_RATE_HZ})})
        self.table: list[RobotField] = robot_fields()
        self.index = {f.name: f for f in self.table}
        self.schema = schema_id(self.table)
        self.rng = random.Random(seed)
        import numpy as np

        p = self.body
        self.plant = SimPlant(p.bike, p.motor, p.sensors, p.physics, np.random.default_rng(seed),
                              lean_deg)
        self.dt = 1.0 / FIRMWARE_RATE_HZ
        self.steps = p.steps_per_control
        self.eeprom_path = eeprom_path
        self.eeprom: dict[str, Any] = self._load_eeprom()
        self.boot_s = boot_s
        self.counters = Counters()
        self.boot_count = 0
        # The six-position values the maker measured and stored when the robot was built.
        self.factory = boot_calibration(self.plant, self.body.model_copy(update={
            "estimator": self.body.estimator.model_copy(update={
                "accel_calibration": "factory", "gyro_calibration_s": 0.0})}))
        self.reset(silent=False)

    # --- EEPROM -------------------------------------------------------------------------

    def _defaults(self) -> dict[str, Any]:
        return {f.name: f.default for f in self.table}

    def _load_eeprom(self) -> dict[str, Any]:
        blank = {"values": self._defaults(), "calibration": None}
        if self.eeprom_path is None or not self.eeprom_path.exists():
            return blank
        try:
            data = json.loads(self.eeprom_path.read_text())
            values = {k: v for k, v in data.get("values", {}).items() if k in self.index}
            return {"values": {**blank["values"], **values}, "calibration": data.get("calibration")}
        except (OSError, ValueError, AttributeError):
            return blank  # a corrupt EEPROM image reads as blank, as the firmware's check does

    def _save_eeprom(self) -> None:
        cal = self.calibration
        self.eeprom = {"values": dict(self.values), "calibration": {
            "accel_sensitivity": list(cal.accel_sensitivity), "accel_bias": list(cal.accel_bias)}}
        if self.eeprom_path is not None:
            self.eeprom_path.write_text(json.dumps(self.eeprom, indent=1))

    # --- reset and configuration ----------------------------------------------------------

    def reset(self, silent: bool) -> None:
        """The microcontroller restarts: RAM values from EEPROM, gyro bias measured again."""
        self.boot_count += 1
        self.boot_id = self.rng.randrange(1, 65536)
        self.values: dict[str, Any] = dict(self.eeprom["values"])
        self.booting_until = time.monotonic() + self.boot_s
        self.send_ready = not silent
        self.mode = "tune"
        self.cycle = 0
        self.tel_every = 0
        self.last_host_s = time.monotonic()
        self.wdt_tripped = False
        self.pass_cmd = BridgeCommand()
        self.acc_positions: dict[str, tuple[float, float, float]] = {}
        cal = self.eeprom.get("calibration")
        accel = self.factory
        if cal:
            accel = Calibration(tuple(cal["accel_sensitivity"]), tuple(cal["accel_bias"]))
        gyro = self._measure_gyro()
        self.calibration = Calibration(accel.accel_sensitivity, accel.accel_bias, gyro)
        self.brain = Brain(brain_config(self._brain_lab(), self._brain_calibration()))
        self.fallen_since: float | None = None

    def _brain_lab(self) -> LabParams:
        """The body's parameters with the robot's values laid over: the firmware's beliefs."""
        flat = {k: v for k, v in self.values.items() if not k.startswith("firmware.")}
        return apply_patch(self.body, unflatten(flat))

    def _measure_gyro(self) -> tuple[float, float, float]:
        """The gyro's bias, averaged while the bike is held still (as at boot)."""
        n = round(self.values["estimator.gyro_calibration_s"] * FIRMWARE_RATE_HZ)
        return gyro_mean(self.plant, n if n > 0 else FIRMWARE_RATE_HZ)

    def _brain_calibration(self) -> Calibration:
        """nominal: the stored accelerometer values are ignored (256 counts/g, no bias)."""
        cal = self.calibration
        if self.values["estimator.accel_calibration"] == "nominal":
            return Calibration(gyro_bias=cal.gyro_bias)
        return cal

    def _reconfigure(self) -> None:
        self.brain.configure(brain_config(self._brain_lab(), self._brain_calibration()))

    @property
    def stop_command(self) -> BridgeCommand:
        return BridgeCommand(0, 0, 255) if self.values["firmware.stop_mode"] == "brake" \
            else BridgeCommand(0, 0, 0)

    @property
    def max_pwm(self) -> int:
        return round(255 * self.values["controller.output_limit_pct"] / 100.0)

    @property
    def booting(self) -> bool:
        return time.monotonic() < self.booting_until

    # --- receiving ------------------------------------------------------------------------

    def receive(self, frame: proto.Frame) -> list[bytes]:
        """Act on one checked frame; the frames to send back."""
        self.counters.rx += 1
        v, s, a = frame.verb, frame.seq, frame.args
        handler = getattr(self, f"_cmd_{v.lower()}", None)
        if handler is None or v not in proto.HOST_VERBS:
            return [self._nak(s, v, "verb")]
        return handler(s, a)

    def _nak(self, seq: int, what: str, reason: str, *extra: object) -> bytes:
        self.counters.nak += 1
        return proto.encode("NAK", seq, what, reason, *extra)

    def _wire_value(self, f: RobotField) -> str:
        v = self.values[f.name]
        if f.kind == "choice":
            return str(v)
        return proto.fmt_num(int(v) if f.kind == "int" else float(v))

    def _bounds(self, f: RobotField) -> tuple[str, str, str]:
        if f.kind == "choice":
            return f.choices[0], f.choices[-1], "|".join(f.choices)
        if f.kind == "int":
            return proto.fmt_num(int(f.lo)), proto.fmt_num(int(f.hi)), f.unit
        return proto.fmt_num(_f32(f.lo)), proto.fmt_num(_f32(f.hi)), f.unit

    def _param_line(self, verb: str, seq: int, f: RobotField) -> bytes:
        return proto.encode(verb, seq, f.name, self._wire_value(f), *self._bounds(f))

    def _cmd_hello(self, s: int, a: tuple[str, ...]) -> list[bytes]:
        return [self._ready(s)]

    def _ready(self, seq: int) -> bytes:
        return proto.encode("READY", seq, f"fw={FIRMWARE_VERSION}", f"schema={self.schema}",
                            f"boot={self.boot_id}", f"rate={FIRMWARE_RATE_HZ}",
                            f"n={len(self.table)}")

    def _cmd_get(self, s: int, a: tuple[str, ...]) -> list[bytes]:
        if len(a) != 1:
            return [self._nak(s, "GET", "args")]
        f = self.index.get(a[0])
        if f is None:
            return [self._nak(s, a[0], "unknown")]
        return [self._param_line("VAL", s, f)]

    def _cmd_list(self, s: int, a: tuple[str, ...]) -> list[bytes]:
        out = [self._param_line("PAR", s, f) for f in self.table]
        return [*out, proto.encode("END", s, "LIST", len(self.table))]

    def _cmd_set(self, s: int, a: tuple[str, ...]) -> list[bytes]:
        if len(a) != 2:
            return [self._nak(s, "SET", "args")]
        name, text = a
        f = self.index.get(name)
        if f is None:
            return [self._nak(s, name, "unknown")]
        lo, hi, unit = self._bounds(f)
        current = self._wire_value(f)
        if f.kind == "choice":
            if text not in f.choices:
                return [self._nak(s, name, "choice", lo, hi, unit, current)]
            value: Any = text
        else:
            num = proto.parse_num(text)
            if num is None or (f.kind == "int" and num != int(num)):
                return [self._nak(s, name, "value", lo, hi, unit, current)]
            value = int(num) if f.kind == "int" else _f32(num)
            if not f.lo <= value <= f.hi and not _f32(f.lo) <= value <= _f32(f.hi):
                return [self._nak(s, name, "range", lo, hi, unit, current)]
        # The one rule that crosses fields: re-arm strictly inside the cutoff.
        cutoff, rearm = "safety.tilt_cutoff_deg", "safety.rearm_deg"
        if name == rearm and value >= self.values[cutoff]:
            return [self._nak(s, name, "conflict", lo, proto.fmt_num(self.values[cutoff]), unit,
                              current)]
        if name == cutoff and value <= self.values[rearm]:
            return [self._nak(s, name, "conflict", proto.fmt_num(self.values[rearm]), hi, unit,
                              current)]
        old = self.values[name]
        self.values[name] = value
        try:
            self._reconfigure()
        except (ParamError, ValueError):
            self.values[name] = old
            return [self._nak(s, name, "value", lo, hi, unit, current)]
        return [proto.encode("ACK", s, name, self._wire_value(f))]

    def _cmd_save(self, s: int, a: tuple[str, ...]) -> list[bytes]:
        self._save_eeprom()
        return [proto.encode("ACK", s, "SAVE", len(self.table))]

    def _cmd_stop(self, s: int, a: tuple[str, ...]) -> list[bytes]:
        self.mode = "stop"
        return [proto.encode("ACK", s, "STOP")]

    def _cmd_mode(self, s: int, a: tuple[str, ...]) -> list[bytes]:
        if len(a) != 1 or a[0] not in proto.MODES:
            return [self._nak(s, "MODE", "choice", "stop", "pass", "|".join(proto.MODES))]
        if a[0] == "pass":
            self.last_host_s = time.monotonic()
            self.wdt_tripped = False
            self.pass_cmd = self.stop_command
        if a[0] == "tune" and self.mode != "tune":
            self.brain.controller.reset()
        self.mode = a[0]
        return [proto.encode("ACK", s, "MODE", self.mode)]

    def _cmd_hb(self, s: int, a: tuple[str, ...]) -> list[bytes]:
        self.last_host_s = time.monotonic()
        up_ms = int((time.monotonic() - self.booting_until + self.boot_s) * 1000)
        return [proto.encode("ACK", s, "HB", f"boot={self.boot_id}", f"up={up_ms}",
                             f"mode={self.mode}")]

    def _cmd_tel(self, s: int, a: tuple[str, ...]) -> list[bytes]:
        rate = proto.parse_num(a[0]) if len(a) == 1 else None
        if rate is None or not 0 <= rate <= TEL_MAX_HZ:
            return [self._nak(s, "TEL", "range", 0, TEL_MAX_HZ, "Hz")]
        self.tel_every = 0 if rate == 0 else max(1, round(FIRMWARE_RATE_HZ / rate))
        actual = 0 if rate == 0 else FIRMWARE_RATE_HZ / self.tel_every
        return [proto.encode("ACK", s, "TEL", float(actual) if actual % 1 else int(actual))]

    def _cmd_stat(self, s: int, a: tuple[str, ...]) -> list[bytes]:
        c = self.counters
        return [proto.encode("STAT", s, *(f"{k}={v}" for k, v in c.__dict__.items()))]

    def _cmd_c(self, s: int, a: tuple[str, ...]) -> list[bytes]:
        n = [proto.parse_num(x) for x in a] if len(a) == 3 else [None]
        if None in n or any(x != int(x) for x in n):  # type: ignore[arg-type]
            return [self._nak(s, "C", "args")]
        in1, in2, pwm = (int(x) for x in n)  # type: ignore[arg-type]
        if in1 not in (0, 1) or in2 not in (0, 1) or not 0 <= pwm <= 255:
            return [self._nak(s, "C", "range", 0, 255, "PWM")]
        if self.mode != "pass":
            return [self._nak(s, "C", "mode")]
        self.pass_cmd = BridgeCommand(in1, in2, min(pwm, self.max_pwm))
        self.last_host_s = time.monotonic()
        self.wdt_tripped = False
        return []

    def _cmd_cal(self, s: int, a: tuple[str, ...]) -> list[bytes]:
        if self.mode != "stop" and a[:1] != ("SHOW",):
            return [self._nak(s, "CAL", "mode")]
        cal = self.calibration
        if a == ("GYRO",):
            gyro = self._measure_gyro()
            self.calibration = Calibration(cal.accel_sensitivity, cal.accel_bias, gyro)
            self._reconfigure()
            return [proto.encode("ACK", s, "CAL", "GYRO", *self.calibration.gyro_bias)]
        if len(a) == 2 and a[0] == "ACC" and a[1] in POSITIONS:
            reading = self._held_accel(a[1])
            self.acc_positions[a[1]] = reading
            return [proto.encode("ACK", s, "CAL", "ACC", a[1], *reading)]
        if a == ("ACC", "DONE"):
            try:
                sens, bias = accel_six_position(self.acc_positions)
            except ValueError:
                return [self._nak(s, "CAL", "missing")]
            self.calibration = Calibration(sens, bias, cal.gyro_bias)
            self.acc_positions = {}
            self._reconfigure()
            return [proto.encode("ACK", s, "CAL", "ACC", *sens, *bias)]
        if a == ("SHOW",):
            return [proto.encode("ACK", s, "CAL", "SHOW", *cal.accel_sensitivity,
                                 *cal.accel_bias, *cal.gyro_bias)]
        return [self._nak(s, "CAL", "args")]

    def _held_accel(self, position: str) -> tuple[float, float, float]:
        """The averaged accelerometer counts with the board held in ``position``."""
        axis = "xyz".index(position[0])
        sign = 1.0 if position.endswith("up") else -1.0
        imu = self.plant.imu
        g = [0.0, 0.0, 0.0]
        g[axis] = sign * G_M_S2
        return tuple(round(g[k] * imu._a_scale[k] + imu._a_bias[k], 1) for k in range(3))  # type: ignore[return-value]

    # --- the loop -------------------------------------------------------------------------

    def tick(self) -> list[bytes]:
        """One control period: read, decide, write the pins, run the body; frames to send."""
        out: list[bytes] = []
        self.cycle += 1
        sample = self.plant.read()
        brain_cmd = self.brain.update(sample, self.dt)
        was_armed = getattr(self, "_was_armed", True)
        armed = self.brain.armed
        if was_armed and not armed:
            self.counters.cut += 1
            out.append(proto.encode("EVT", self.cycle & 0xFFFF, "CUTOFF"))
        elif armed and not was_armed:
            out.append(proto.encode("EVT", self.cycle & 0xFFFF, "REARM"))
        self._was_armed = armed

        now = time.monotonic()
        if self.mode == "pass" and not self.wdt_tripped \
                and now - self.last_host_s > self.values["firmware.watchdog_ms"] / 1000.0:
            self.wdt_tripped = True
            self.counters.wdt += 1
            out.append(proto.encode("EVT", self.cycle & 0xFFFF, "WDT"))

        if not armed or self.mode == "stop" or (self.mode == "pass" and self.wdt_tripped):
            cmd = self.stop_command
        elif self.mode == "pass":
            cmd = self.pass_cmd
        else:
            cmd = brain_cmd
        self.plant.command(cmd.in1, cmd.in2, cmd.pwm)
        self.plant.advance(self.steps)
        self._restand(now)

        seq = self.cycle & 0xFFFF
        if self.mode == "pass":
            flags = (1 if armed else 0) | (2 if self.wdt_tripped else 0)
            out.append(proto.encode("RAW", seq, *sample.accel, *sample.gyro, *sample.mag,
                                    sample.encoder_count, cmd.in1, cmd.in2, cmd.pwm, flags))
        elif self.tel_every and self.cycle % self.tel_every == 0:
            b = self.brain
            out.append(proto.encode(
                "TEL", seq, int(self.cycle * self.dt * 1000), round(math.degrees(b.lean_rad), 3),
                round(math.degrees(b.lean_rate_rad_s), 2), round(b.wheel_speed_rad_s, 2),
                round(b.torque_demand_nm, 4), cmd.in1, cmd.in2, cmd.pwm, int(armed), self.mode))
        return out

    def _restand(self, now: float) -> None:
        """A fallen bike is stood back up after a while, as a learner's hand would."""
        if not self.plant.world.fallen:
            self.fallen_since = None
        elif self.fallen_since is None:
            self.fallen_since = now
        elif now - self.fallen_since > RESTAND_AFTER_S:
            self.plant.reset(0.0)
            self.fallen_since = None


def gyro_mean(plant: SimPlant, n: int) -> tuple[float, float, float]:
    from control.calibration import gyro_still

    return gyro_still(plant.still_gyro_samples(n))


# --- transports -----------------------------------------------------------------------------


class _Pty:
    """A pseudo-terminal: we hold the master, a client opens the slave path."""

    def __init__(self) -> None:
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)
        os.set_blocking(self.master, False)
        self.path = os.ttyname(self.slave)
        self.url = self.path

    def fileno(self) -> int:
        return self.master

    def read(self) -> bytes | None:
        try:
            return os.read(self.master, 4096)
        except BlockingIOError:
            return b""
        except OSError as e:
            if e.errno == errno.EIO:
                return b""
            raise

    def write(self, data: bytes) -> bool:
        try:
            return os.write(self.master, data) == len(data)
        except (BlockingIOError, OSError):
            return False

    def poll_connect(self) -> bool:
        return False

    def connected(self) -> bool:
        return True

    def close(self) -> None:
        for fd in (self.master, self.slave):
            with contextlib.suppress(OSError):
                os.close(fd)


class _Tcp:
    """A TCP port taking one client at a time; a new connection resets the robot."""

    def __init__(self, host: str, port: int) -> None:
        self.server = socket.create_server((host, port))
        self.server.setblocking(False)
        self.port = self.server.getsockname()[1]
        self.url = f"socket://{host}:{self.port}"
        self.client: socket.socket | None = None

    def fileno(self) -> int:
        return self.client.fileno() if self.client else self.server.fileno()

    def poll_connect(self) -> bool:
        try:
            conn, _ = self.server.accept()
        except BlockingIOError:
            return False
        if self.client is not None:
            self.client.close()
        conn.setblocking(False)
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.client = conn
        return True

    def connected(self) -> bool:
        return self.client is not None

    def read(self) -> bytes | None:
        if self.client is None:
            return b""
        try:
            data = self.client.recv(4096)
        except BlockingIOError:
            return b""
        except OSError:
            data = b""
        if data == b"":
            self.client.close()
            self.client = None
        return data

    def write(self, data: bytes) -> bool:
        if self.client is None:
            return False
        try:
            return self.client.send(data) == len(data)
        except (BlockingIOError, OSError):
            return False

    def close(self) -> None:
        if self.client:
            self.client.close()
        self.server.close()


class FakeBot:
    """The robot on a transport, paced in real time by a thread of its own."""

    def __init__(
        self, body: LabParams | None = None, *, transport: str = "pty", host: str = "127.0.0.1",
        port: int = 0, seed: int = 0, lean_deg: float = 0.0, faults: Faults | None = None,
        eeprom_path: Path | None = None, boot_s: float = 0.3,
    ) -> None:
        self.robot = Robot(body or LabParams(), seed, lean_deg, eeprom_path, boot_s)
        self.faults = faults or Faults()
        self._rand = random.Random(self.faults.seed)
        self.link = _Pty() if transport == "pty" else _Tcp(host, port)
        self.url = self.link.url
        self.parser = proto.LineParser()
        self._delayed: list[tuple[float, bytes]] = []
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._reset_request: bool | None = None
        self._thread: threading.Thread | None = None
        self.overruns = 0
        self.cycles = 0

    # control from the outside (tests, signals)
    def reset(self, silent: bool = False) -> None:
        """Reset the robot at the next loop (silent: no READY)."""
        self._reset_request = silent

    def start(self) -> FakeBot:
        self._thread = threading.Thread(target=self._run, name="fakebot", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread:
            self._thread.join(timeout=2)
        self.link.close()

    def __enter__(self) -> FakeBot:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    # the wire, with faults
    def _send(self, frames: list[bytes], reply: bool) -> None:
        f = self.faults
        for line in frames:
            if f.drop_tx and self._rand.random() < f.drop_tx:
                continue
            if f.corrupt_tx and self._rand.random() < f.corrupt_tx:
                line = _flip_bit(line, self._rand)
            copies = 2 if reply and f.duplicate_tx and self._rand.random() < f.duplicate_tx else 1
            for _ in range(copies):
                if reply and f.delay_tx_s > 0:
                    self._delayed.append((time.monotonic() + f.delay_tx_s, line))
                elif not self.link.write(line):
                    self.robot.counters.txdrop += 1

    def _flush_delayed(self) -> None:
        now = time.monotonic()
        due = [x for x in self._delayed if x[0] <= now]
        self._delayed = [x for x in self._delayed if x[0] > now]
        for _, line in due:
            if not self.link.write(line):
                self.robot.counters.txdrop += 1

    def _receive(self, data: bytes) -> None:
        robot = self.robot
        f = self.faults
        if robot.booting:
            return  # the bootloader eats what arrives while it runs
        if f.drop_rx or f.corrupt_rx:
            data = self._rx_faults(data)
        before = self.parser.stats
        crc0, long0, bad0 = before.crc, before.long, before.bad
        frames = self.parser.feed(data)
        st = self.parser.stats
        robot.counters.crc += st.crc - crc0
        robot.counters.long += st.long - long0
        robot.counters.bad += st.bad - bad0
        for frame in frames:
            self._send(robot.receive(frame), reply=True)

    def _rx_faults(self, data: bytes) -> bytes:
        out = bytearray()
        for line in data.splitlines(keepends=True):
            if self.faults.drop_rx and self._rand.random() < self.faults.drop_rx:
                continue
            if self.faults.corrupt_rx and self._rand.random() < self.faults.corrupt_rx:
                line = _flip_bit(line, self._rand)
            out += line
        return bytes(out)

    def _run(self) -> None:
        period = 1.0 / FIRMWARE_RATE_HZ
        next_t = time.monotonic()
        robot = self.robot
        while not self._stop.is_set():
            if self.link.poll_connect():
                self._reset_request = False
            if self._reset_request is not None:
                silent = self._reset_request
                self._reset_request = None
                robot.reset(silent)
                self.parser = proto.LineParser()
            data = self.link.read()
            if data:
                self._receive(data)
            if not robot.booting:
                if robot.send_ready:
                    robot.send_ready = False
                    self._send([robot._ready(0)], reply=False)
                self._send(robot.tick(), reply=False)
                self.cycles += 1
            self._flush_delayed()
            next_t += period
            now = time.monotonic()
            if now > next_t:
                missed = int((now - next_t) / period)
                if missed:
                    self.overruns += missed
                    next_t += missed * period
            # Sleep until the deadline, waking early for bytes from the host.
            timeout = max(0.0, next_t - time.monotonic())
            while timeout > 0 and not self._stop.is_set():
                try:
                    ready, _, _ = select.select([self.link.fileno()], [], [], timeout)
                except (OSError, ValueError):
                    ready = []
                    time.sleep(timeout)
                if ready:
                    if self.link.poll_connect():
                        self._reset_request = False
                        break
                    data = self.link.read()
                    if data and self._reset_request is None:
                        self._receive(data)
                    elif not data:
                        time.sleep(min(timeout, 0.001))
                timeout = next_t - time.monotonic()


def _flip_bit(line: bytes, rand: random.Random) -> bytes:
    b = bytearray(line)
    if len(b) > 1:
        i = rand.randrange(len(b) - 1)  # keep the newline so the damage stays in one line
        b[i] ^= 1 << rand.randrange(7)
        if b[i] == 0x0A:
            b[i] = 0x0B
    return bytes(b)


# --- command line ---------------------------------------------------------------------------


def _probability(text: str) -> float:
    try:
        p = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not 0.0 <= p <= 1.0:
        raise argparse.ArgumentTypeError(f"{text!r} is not a probability between 0 and 1")
    return p


def _seconds(text: str) -> float:
    try:
        s = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number of seconds") from None
    if not 0.0 <= s <= 60.0 or not math.isfinite(s):
        raise argparse.ArgumentTypeError(f"{text!r} must be between 0 and 60 s")
    return s


def configure_parser(p: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """The fakebot's flags, on a parser of the caller's."""
    p.add_argument("--tcp", metavar="PORT", type=int, default=None,
                   help="serve on TCP PORT (0 = any free port) instead of a pseudo-terminal")
    p.add_argument("--host", default="127.0.0.1", help="address to bind with --tcp")
    p.add_argument("--seed", type=int, default=0, help="random seed of the simulated body")
    p.add_argument("--lean", type=float, default=0.0, metavar="DEG", help="starting lean")
    p.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                   help="a body parameter, e.g. bike.imu_offset_deg=1 (repeatable)")
    p.add_argument("--eeprom", type=Path, default=None, metavar="FILE",
                   help="keep the robot's EEPROM in this JSON file across runs")
    p.add_argument("--boot-s", type=_seconds, default=0.3, help="boot time before READY")
    p.add_argument("--drop-rx", type=_probability, default=0.0, help="lose host lines")
    p.add_argument("--drop-tx", type=_probability, default=0.0, help="lose robot lines")
    p.add_argument("--corrupt-rx", type=_probability, default=0.0, help="flip a bit in host lines")
    p.add_argument("--corrupt-tx", type=_probability, default=0.0,
                   help="flip a bit in robot lines")
    p.add_argument("--duplicate-tx", type=_probability, default=0.0, help="send replies twice")
    p.add_argument("--delay-tx", type=_seconds, default=0.0, metavar="S", help="hold replies back")
    p.add_argument("--reset-every", type=_seconds, default=0.0, metavar="S",
                   help="silently reset the robot every S seconds (0 = never); SIGUSR1 resets once")
    return p


def add_fakebot_parser(subparsers) -> argparse.ArgumentParser:
    """Register ``bikelab fakebot`` on an argparse subparsers object."""
    p = subparsers.add_parser("fakebot", help="the simulated robot behind the serial protocol",
                              description=__doc__.split("\n\n")[0])
    configure_parser(p)
    p.set_defaults(func=run_from_args)
    return p


def run_from_args(args: argparse.Namespace) -> int:
    try:
        body = with_assignments(LabParams(), args.set)
    except ParamError as exc:
        print(f"fakebot: {exc}", file=sys.stderr)
        return 2
    faults = Faults(args.drop_rx, args.drop_tx, args.corrupt_rx, args.corrupt_tx,
                    args.duplicate_tx, args.delay_tx, args.seed)
    try:
        bot = FakeBot(body, transport="pty" if args.tcp is None else "tcp", host=args.host,
                      port=args.tcp or 0, seed=args.seed, lean_deg=args.lean, faults=faults,
                      eeprom_path=args.eeprom, boot_s=args.boot_s)
    except OSError as exc:
        print(f"fakebot: cannot open the port: {exc}", file=sys.stderr)
        return 2
    except (ParamError, ValueError) as exc:
        print(f"fakebot: {exc}", file=sys.stderr)
        return 2
    with contextlib.suppress(ValueError):  # not the main thread: no signal
        signal.signal(signal.SIGUSR1, lambda *_: bot.reset(silent=True))
    print(f"fakebot: serving on {bot.url}", flush=True)
    bot.start()
    try:
        last_reset = time.monotonic()
        while True:
            time.sleep(0.1)
            if args.reset_every and time.monotonic() - last_reset > args.reset_every:
                bot.reset(silent=True)
                last_reset = time.monotonic()
    except KeyboardInterrupt:
        pass
    finally:
        bot.stop()
    return 0


def main(argv: list[str] | None = None) -> int:
    """``python -m app.robot.fakebot [flags]``."""
    parser = configure_parser(argparse.ArgumentParser(prog="bikelab fakebot",
                                                      description=__doc__.split("\n\n")[0]))
    return run_from_args(parser.parse_args(argv))


if __name__ == "__main__":
    raise SystemExit(main())
