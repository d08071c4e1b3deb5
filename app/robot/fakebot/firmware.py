"""The firmware's behaviour on a simulated body: frames in, frames out, one loop a tick.

It follows docs/protocol.md as firmware/core/robot.cpp does, answer for answer: READY and the
version handshake, GET/LIST/SET by name or index, transactions (BEGIN/PUT/COMMIT/ABORT),
SAVE/RESET/RELOAD on a byte-exact EEPROM image, the last few answers remembered so a
repeated request is answered without acting twice, calibrations that take their samples
over the loop (``RUN`` progress, then the answer), modes, the staged link-loss failsafe,
the tilt cutoff with hysteresis and the output clamp. The body is app.core.simbike's
SimPlant and the brain control.brain.Brain.

Longer than 400 lines on purpose: the protocol is one state machine (the handshake, the
open transaction, the remembered answers, the calibration under way, the failsafe stage),
kept in one class with one handler per verb, as robot.cpp keeps it, so the two can be read
side by side; the EEPROM image, the transports and the faults live in their own modules.
"""

from __future__ import annotations

import collections
import math
import random
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from app.core.params import LabParams, ParamError, apply_patch, unflatten
from app.core.simbike import brain_config
from app.robot import protocol as proto
from app.robot.fakebot.eeprom import Eeprom, Image
from app.robot.table import FIRMWARE_RATE_HZ, RobotField, robot_fields, schema_id
from control.brain import Brain
from control.calibration import POSITIONS, Calibration, accel_six_position
from control.hw import BridgeCommand
from control.safety import rearm_within_cutoff
from sim.params import G_M_S2
from sim.plant import SimPlant

FIRMWARE_VERSION = "0.2.0"
TEL_MAX_HZ = 100
RESTAND_AFTER_S = 2.0
ACCEL_CAL_SAMPLES = 100
REMEMBERED = 2  # answers kept for repeated requests (and the last COMMIT that took)
ANSWER_MAX = 72  # bytes of a remembered answer's body; a longer one (a NAK) is run again
UNCACHED = frozenset({"LIST", "C", "HB"})  # run again (C has no answer)


def _f32(x: float) -> float:
    return proto.quantize(x)


class Counters:
    """What STAT reports, in its order."""

    FIELDS = ("rx", "crc", "long", "bad", "nak", "wdt", "cut", "txdrop", "over", "dup")

    def __init__(self) -> None:
        for k in self.FIELDS:
            setattr(self, k, 0)

    def items(self) -> list[tuple[str, int]]:
        return [(k, getattr(self, k)) for k in self.FIELDS]


class Robot:
    """The firmware on a simulated body. Not thread-safe: one thread calls ``receive`` and
    ``tick``."""

    def __init__(
        self, body: LabParams, seed: int = 0, lean_deg: float = 0.0,
        eeprom_path: Path | None = None, boot_s: float = 0.3,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self._clock = clock  # the watchdog's and the uptime's clock (seconds)
        self.body = body.model_copy(update={
            "controller": body.controller.model_copy(update={"rate_hz": FIRMWARE_RATE_HZ})})
        self.table: list[RobotField] = robot_fields()
        self.index = {f.name: f for f in self.table}
        self.position = {f.name: i for i, f in enumerate(self.table)}
        self.schema = schema_id(self.table)
        self.rng = random.Random(seed)
        import numpy as np

        p = self.body
        self.plant = SimPlant(p.bike, p.motor, p.sensors, p.physics, np.random.default_rng(seed),
                              lean_deg)
        self.dt = 1.0 / FIRMWARE_RATE_HZ
        self.steps = p.steps_per_control
        self.eeprom = Eeprom(eeprom_path)
        self.boot_s = boot_s
        self.reset(silent=False)

    # --- values as floats (the EEPROM's and the hash's form) -------------------------------

    def _as_float(self, f: RobotField, v: Any) -> float:
        if f.kind == "choice":
            return float(f.choices.index(v))
        return float(v)

    def _from_float(self, f: RobotField, x: float) -> Any:
        if f.kind == "choice":
            return f.choices[int(x)]
        return int(x) if f.kind == "int" else x

    def _bounds_f32(self, f: RobotField) -> tuple[float, float]:
        return (_f32(f.lo), _f32(f.hi)) if f.kind == "float" else (f.lo, f.hi)

    def values_hash(self, values: dict[str, Any] | None = None) -> str:
        values = self.values if values is None else values
        return proto.values_hash([self._as_float(f, values[f.name]) for f in self.table])

    def _defaults(self) -> dict[str, Any]:
        return {f.name: (_f32(f.default) if f.kind == "float" else f.default) for f in self.table}

    def _load(self) -> Image | str:
        return self.eeprom.load(self.schema, [self._bounds_f32(f) for f in self.table])

    def _save(self) -> None:
        cal = self.calibration
        self.eeprom.store(self.schema, Image(
            tuple(self._as_float(f, self.values[f.name]) for f in self.table),
            tuple(cal.accel_sensitivity), tuple(cal.accel_bias)))  # type: ignore[arg-type]

    def _apply_image(self, image: Image) -> None:
        self.values = {f.name: self._from_float(f, x)
                       for f, x in zip(self.table, image.values, strict=True)}
        self.accel = Calibration(image.accel_sensitivity, image.accel_bias)

    # --- reset and configuration ----------------------------------------------------------

    def reset(self, silent: bool) -> None:
        """The microcontroller restarts: RAM values from EEPROM (defaults and a reason if the
        image is bad), the boot counter bumped, the gyro bias measured again."""
        self.values: dict[str, Any] = self._defaults()
        self.accel = Calibration()  # a blank EEPROM: 256 counts/g and no bias, as the firmware
        image = self._load()
        self.eeprom_state = "ok" if isinstance(image, Image) else image
        if isinstance(image, Image):
            self._apply_image(image)
        self.boot_id = self.eeprom.bump_boot()
        self.dirty = False
        self.counters = Counters()
        self.booting_until = self._clock() + self.boot_s
        self.send_ready = not silent
        self.mode = "tune"
        self.cycle = 0
        self.tel_every = 0
        self.hello = False
        self.staged: dict[str, Any] | None = None
        self.staged_names: set[str] = set()
        self.begin_key = (-1, -1)
        self.last_commit: tuple[int, int, list[bytes]] = (-1, -1, [])
        self.answers: collections.deque[tuple[int, int, list[bytes]]] = \
            collections.deque(maxlen=REMEMBERED)
        self.last_host_s = self._clock()
        self.late_sent = False
        self.wdt_tripped = False
        self.pass_cmd = BridgeCommand()
        self.acc_positions: dict[str, tuple[float, float, float]] = {}
        self.cal_job: dict[str, Any] | None = None
        self.last_tick_s: float | None = None
        self.window_start_s = self._clock()
        self.window_ticks = 0
        self.loop_hz = 0
        self.late = 0
        self.calibration = Calibration(self.accel.accel_sensitivity, self.accel.accel_bias,
                                       self._measure_gyro())
        self.brain = Brain(brain_config(self._brain_lab(), self._brain_calibration()))
        self._was_armed = True
        self.fallen_since: float | None = None

    def boot_frames(self) -> list[bytes]:
        """What the robot sends once it is up: READY, and why the EEPROM was not used."""
        out = [self._ready(0)]
        if self.eeprom_state != "ok":
            out.append(proto.encode("EVT", 0, "EEPROM", self.eeprom_state))
        return out

    def _brain_lab(self) -> LabParams:
        """The body's parameters with the robot's values laid over: the firmware's beliefs.

        A 32-bit float at a bound (0.01 is 0.0099999998) is the bound for the schema."""
        flat = {}
        for f in self.table:
            if f.name.startswith("firmware."):
                continue
            v = self.values[f.name]
            flat[f.name] = min(max(v, f.lo), f.hi) if f.kind == "float" else v
        return apply_patch(self.body, unflatten(flat))

    def _measure_gyro(self) -> tuple[float, float, float]:
        """The gyro's bias, averaged while the bike is held still (as at boot)."""
        from control.calibration import gyro_still

        n = self._gyro_samples()
        return gyro_still(self.plant.still_gyro_samples(n))

    def _gyro_samples(self) -> int:
        n = round(self.values["estimator.gyro_calibration_s"] * FIRMWARE_RATE_HZ)
        return n if n > 0 else FIRMWARE_RATE_HZ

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
        return self._clock() < self.booting_until

    # --- receiving ------------------------------------------------------------------------

    def receive(self, frame: proto.Frame) -> list[bytes]:
        """Act on one checked frame; the frames to send back."""
        self.counters.rx += 1
        v, s, a = frame.verb, frame.seq, frame.args
        key = proto.crc16(frame.body().encode())
        if v not in UNCACHED:
            for seq, crc, answer in (*self.answers, self.last_commit):
                if seq == s and crc == key:
                    self.counters.dup += 1
                    return list(answer)
        if not self.hello and v not in ("HELLO", "STOP"):
            out = [self._nak(s, v, "version", proto.PROTOCOL_VERSION)]
        else:
            handler = getattr(self, f"_cmd_{v.lower()}", None)
            if handler is None or v not in proto.HOST_VERBS:
                out = [self._nak(s, v, "verb")]
            else:
                out = handler(s, a, key)
        if v not in UNCACHED and out and not out[0].startswith((b"RUN ", b"READY ")) \
                and len(out[0]) - 6 <= ANSWER_MAX:
            self.answers.append((s, key, out[:1]))  # the answer's first line
        return out

    def _nak(self, seq: int, what: str, reason: str, *extra: object) -> bytes:
        self.counters.nak += 1
        return proto.encode("NAK", seq, what, reason, *extra)

    def _text(self, f: RobotField, v: Any) -> str:
        if f.kind == "choice":
            return str(v)
        return proto.fmt_num(int(v) if f.kind == "int" else float(v))

    def _wire_value(self, f: RobotField) -> str:
        return self._text(f, self.values[f.name])

    def _bounds(self, f: RobotField) -> tuple[str, str, str]:
        if f.kind == "choice":
            return f.choices[0], f.choices[-1], "|".join(f.choices)
        if f.kind == "int":
            return proto.fmt_num(int(f.lo)), proto.fmt_num(int(f.hi)), f.unit
        return proto.fmt_num(_f32(f.lo)), proto.fmt_num(_f32(f.hi)), f.unit

    def _param_line(self, verb: str, seq: int, f: RobotField) -> bytes:
        return proto.encode(verb, seq, self.position[f.name], f.name, f.kind,
                            self._wire_value(f), *self._bounds(f))

    def _find(self, text: str) -> RobotField | None:
        """A parameter by name, or by index (digits only, no leading zero)."""
        if text.isascii() and text.isdigit():
            i = int(text)
            ok = str(i) == text and i < len(self.table)
            return self.table[i] if ok else None
        return self.index.get(text)

    def _ready(self, seq: int) -> bytes:
        return proto.encode("READY", seq, f"fw={FIRMWARE_VERSION}",
                            f"proto={proto.PROTOCOL_VERSION}", f"schema={self.schema}",
                            f"boot={self.boot_id}", f"rate={FIRMWARE_RATE_HZ}",
                            f"n={len(self.table)}", f"ee={self.eeprom_state}")

    def _cmd_hello(self, s: int, a: tuple[str, ...], key: int) -> list[bytes]:
        if a[:1] != (str(proto.PROTOCOL_VERSION),):
            return [self._nak(s, "HELLO", "version", proto.PROTOCOL_VERSION)]
        self.hello = True
        self.staged = None
        self.answers.clear()
        self.last_commit = (-1, -1, [])
        return [self._ready(s)]

    def _cmd_get(self, s: int, a: tuple[str, ...], key: int) -> list[bytes]:
        if len(a) != 1:
            return [self._nak(s, "GET", "args")]
        f = self._find(a[0])
        if f is None:
            return [self._nak(s, a[0], "unknown")]
        return [self._param_line("VAL", s, f)]

    def _cmd_list(self, s: int, a: tuple[str, ...], key: int) -> list[bytes]:
        out = [self._param_line("PAR", s, f) for f in self.table]
        return [*out, proto.encode("END", s, "LIST", len(self.table), self.values_hash())]

    def _check(self, s: int, a: tuple[str, ...], verb: str, into: dict[str, Any]) \
            -> tuple[RobotField, Any] | bytes:
        """A write's own checks (args, name, value, range, choice) against ``into``: the
        field and the value it would hold, or the NAK."""
        if len(a) != 2:
            return self._nak(s, verb, "args")
        f = self._find(a[0])
        if f is None:
            return self._nak(s, a[0], "unknown")
        text = a[1]
        lo, hi, unit = self._bounds(f)
        current = self._text(f, into[f.name])
        if f.kind == "choice":
            if text not in f.choices:
                return self._nak(s, f.name, "choice", lo, hi, unit, current)
            return f, text
        num = proto.parse_num(text)
        if num is None or (f.kind == "int" and num != int(num)):
            return self._nak(s, f.name, "value", lo, hi, unit, current)
        value = int(num) if f.kind == "int" else _f32(num)
        blo, bhi = self._bounds_f32(f)
        if not blo <= value <= bhi:
            return self._nak(s, f.name, "range", lo, hi, unit, current)
        return f, value

    def _conflict(self, s: int, values: dict[str, Any], name: str) -> bytes | None:
        """The one rule that crosses fields: re-arm strictly inside the cutoff."""
        cutoff, rearm = "safety.tilt_cutoff_deg", "safety.rearm_deg"
        if rearm_within_cutoff(values[rearm], values[cutoff]):
            return None
        f = self.index[name]
        lo, hi, unit = self._bounds(f)
        current = self._wire_value(f)
        if name == cutoff:
            return self._nak(s, name, "conflict", proto.fmt_num(values[rearm]), hi, unit, current)
        return self._nak(s, rearm, "conflict", lo, proto.fmt_num(values[cutoff]), unit, current)

    def _cmd_set(self, s: int, a: tuple[str, ...], key: int) -> list[bytes]:
        checked = self._check(s, a, "SET", self.values)
        if isinstance(checked, bytes):
            return [checked]
        f, value = checked
        trial = {**self.values, f.name: value}
        nak = self._conflict(s, trial, f.name)
        if nak is not None:
            return [nak]
        if not self._install(trial):
            return [self._nak(s, f.name, "value", *self._bounds(f), self._wire_value(f))]
        self.dirty = True
        return [proto.encode("ACK", s, f.name, self._wire_value(f))]

    def _install(self, values: dict[str, Any]) -> bool:
        """Put ``values`` in force, or keep the old ones if the brain refuses them."""
        old, self.values = self.values, values
        try:
            self._reconfigure()
        except (ParamError, ValueError):
            self.values = old
            self._reconfigure()
            return False
        return True

    def _cmd_begin(self, s: int, a: tuple[str, ...], key: int) -> list[bytes]:
        if self.staged is not None and self.begin_key == (s, key):
            return [proto.encode("ACK", s, "BEGIN")]  # this transaction's BEGIN again
        self.begin_key = (s, key)
        self.staged = dict(self.values)
        self.staged_names = set()
        return [proto.encode("ACK", s, "BEGIN")]

    def _cmd_put(self, s: int, a: tuple[str, ...], key: int) -> list[bytes]:
        if len(a) != 2:
            return [self._nak(s, "PUT", "args")]
        if self.staged is None:
            return [self._nak(s, "PUT", "order")]
        checked = self._check(s, a, "PUT", self.staged)
        if isinstance(checked, bytes):
            return [checked]
        f, value = checked
        self.staged[f.name] = value
        self.staged_names.add(f.name)
        return [proto.encode("ACK", s, f.name, self._text(f, value))]

    def _cmd_commit(self, s: int, a: tuple[str, ...], key: int) -> list[bytes]:
        if self.staged is None:
            return [self._nak(s, "COMMIT", "order")]
        n = proto.parse_num(a[0]) if len(a) == 1 else None
        if n is None or n != int(n):
            return [self._nak(s, "COMMIT", "args")]
        if int(n) != len(self.staged_names):
            return [self._nak(s, "COMMIT", "missing", len(self.staged_names))]
        nak = self._conflict(s, self.staged, "safety.rearm_deg")
        if nak is not None:
            return [nak]
        changed = sum(self.staged[k] != self.values[k] for k in self.values)
        if not self._install(self.staged):
            return [self._nak(s, "COMMIT", "value")]
        self.staged = None
        self.dirty = self.dirty or changed > 0
        answer = [proto.encode("ACK", s, "COMMIT", changed, self.values_hash())]
        self.last_commit = (s, key, answer)  # and, as every answer, in the ring below
        return answer

    def _cmd_abort(self, s: int, a: tuple[str, ...], key: int) -> list[bytes]:
        self.staged = None
        return [proto.encode("ACK", s, "ABORT")]

    def _cmd_save(self, s: int, a: tuple[str, ...], key: int) -> list[bytes]:
        self._save()
        self.dirty = False
        return [proto.encode("ACK", s, "SAVE", len(self.table))]

    def _changed(self, s: int, verb: str) -> list[bytes]:
        self._reconfigure()
        h = self.values_hash()
        return [proto.encode("ACK", s, verb, h), proto.encode("EVT", self.cycle & 0xFFFF,
                                                              "CHANGED", h)]

    def _cmd_reset(self, s: int, a: tuple[str, ...], key: int) -> list[bytes]:
        self.values = self._defaults()
        self.dirty = True
        return self._changed(s, "RESET")

    def _cmd_reload(self, s: int, a: tuple[str, ...], key: int) -> list[bytes]:
        image = self._load()
        if not isinstance(image, Image):
            return [self._nak(s, "RELOAD", "eeprom", image)]
        self._apply_image(image)
        cal = self.calibration
        self.calibration = Calibration(self.accel.accel_sensitivity, self.accel.accel_bias,
                                       cal.gyro_bias)
        self.dirty = False
        return self._changed(s, "RELOAD")

    def _cmd_stop(self, s: int, a: tuple[str, ...], key: int) -> list[bytes]:
        self.mode = "stop"
        return [proto.encode("ACK", s, "STOP")]

    def _cmd_mode(self, s: int, a: tuple[str, ...], key: int) -> list[bytes]:
        if len(a) != 1 or a[0] not in proto.MODES:
            return [self._nak(s, "MODE", "choice", "stop", "pass", "|".join(proto.MODES))]
        if a[0] == "pass":
            self._host_seen()
            self.pass_cmd = self.stop_command
        if a[0] == "tune" and self.mode != "tune":
            self.brain.controller.reset()
        self.mode = a[0]
        return [proto.encode("ACK", s, "MODE", self.mode)]

    def _host_seen(self) -> None:
        self.last_host_s = self._clock()
        self.late_sent = False
        self.wdt_tripped = False

    def _cmd_hb(self, s: int, a: tuple[str, ...], key: int) -> list[bytes]:
        self.last_host_s = self._clock()  # the watchdog's clock; a C resumes the wheel
        self.late_sent = False
        up_ms = int((self._clock() - self.booting_until + self.boot_s) * 1000)
        return [proto.encode("ACK", s, "HB", f"boot={self.boot_id}", f"up={up_ms}",
                             f"mode={self.mode}", f"hash={self.values_hash()}",
                             f"dirty={int(self.dirty)}", f"hz={self.loop_hz}",
                             f"over={self.counters.over}", f"late={self.late}")]

    def _cmd_tel(self, s: int, a: tuple[str, ...], key: int) -> list[bytes]:
        rate = proto.parse_num(a[0]) if len(a) == 1 else None
        rate = None if rate is None else _f32(rate)  # as the robot holds it (1e-50 is 0)
        if rate is None or not (rate == 0 or 1 <= rate <= TEL_MAX_HZ):
            return [self._nak(s, "TEL", "range", 0, TEL_MAX_HZ, "Hz")]
        self.tel_every = 0 if rate == 0 else math.floor(FIRMWARE_RATE_HZ / rate + 0.5)
        actual = 0 if rate == 0 else FIRMWARE_RATE_HZ / self.tel_every
        return [proto.encode("ACK", s, "TEL", float(actual) if actual % 1 else int(actual))]

    def _cmd_stat(self, s: int, a: tuple[str, ...], key: int) -> list[bytes]:
        return [proto.encode("STAT", s, *(f"{k}={v}" for k, v in self.counters.items()))]

    def _cmd_c(self, s: int, a: tuple[str, ...], key: int) -> list[bytes]:
        n = [proto.parse_num(x) for x in a] if len(a) == 3 else [None]
        if None in n or any(x != int(x) for x in n):  # type: ignore[arg-type]
            return [self._nak(s, "C", "args")]
        in1, in2, pwm = (int(x) for x in n)  # type: ignore[arg-type]
        if in1 not in (0, 1) or in2 not in (0, 1) or not 0 <= pwm <= 255:
            return [self._nak(s, "C", "range", 0, 255, "PWM")]
        if self.mode != "pass":
            return [self._nak(s, "C", "mode")]
        self.pass_cmd = BridgeCommand(in1, in2, min(pwm, self.max_pwm))
        self._host_seen()
        return []

    # --- calibration: samples over the loop, like the firmware ---------------------------

    def _cmd_cal(self, s: int, a: tuple[str, ...], key: int) -> list[bytes]:
        cal = self.calibration
        job = self.cal_job
        if a == ("SHOW",):
            return [proto.encode("ACK", s, "CAL", "SHOW", *cal.accel_sensitivity,
                                 *cal.accel_bias, *cal.gyro_bias)]
        if job is not None and (job["seq"], job["key"]) == (s, key):
            return [self._progress()]  # the same request again: how far it has got
        if self.mode != "stop" or job is not None:
            return [self._nak(s, "CAL", "busy" if job is not None else "mode")]
        if a == ("GYRO",):
            total, what = self._gyro_samples(), "GYRO"
        elif a == ("ACC", "DONE"):
            try:
                sens, bias = accel_six_position(self.acc_positions)
            except ValueError:
                return [self._nak(s, "CAL", "missing")]
            if not all(x > 0 for x in sens):
                return [self._nak(s, "CAL", "value")]
            sens = tuple(_f32(x) for x in sens)
            bias = tuple(_f32(x) for x in bias)
            self.calibration = Calibration(sens, bias, cal.gyro_bias)
            self.acc_positions = {}
            self._reconfigure()
            return [proto.encode("ACK", s, "CAL", "ACC", *sens, *bias)]
        elif len(a) == 2 and a[0] == "ACC" and a[1] in POSITIONS:
            total, what = ACCEL_CAL_SAMPLES, a[1]
        else:
            return [self._nak(s, "CAL", "args")]
        self.cal_job = {"seq": s, "key": key, "what": what, "done": 0, "total": total,
                        "sum": [0, 0, 0]}
        return [self._progress()]

    def _progress(self) -> bytes:
        job = self.cal_job
        assert job is not None
        return proto.encode("RUN", job["seq"], "CAL", job["done"], job["total"])

    def _held_accel(self, position: str) -> tuple[int, int, int]:
        """One accelerometer reading with the board held in ``position``."""
        g = [0.0, 0.0, 0.0]
        g["xyz".index(position[0])] = G_M_S2 if position.endswith("up") else -G_M_S2
        return self.plant.imu.held_accel((g[0], g[1], g[2]))

    def _cal_step(self) -> list[bytes]:
        job = self.cal_job
        if job is None:
            return []
        if job["what"] == "GYRO":
            sample = self.plant.still_gyro_samples(1)[0]
        else:
            sample = self._held_accel(job["what"])
        for k in range(3):
            job["sum"][k] += sample[k]
        job["done"] += 1
        if job["done"] < job["total"]:
            return []
        n = job["total"]
        mean = tuple(_f32(x / n) for x in job["sum"])
        cal = self.calibration
        if job["what"] == "GYRO":
            self.calibration = Calibration(cal.accel_sensitivity, cal.accel_bias, mean)
            self._reconfigure()
            answer = proto.encode("ACK", job["seq"], "CAL", "GYRO", *mean)
        else:
            self.acc_positions[job["what"]] = mean
            answer = proto.encode("ACK", job["seq"], "CAL", "ACC", job["what"], *mean)
        if len(answer) - 6 <= ANSWER_MAX:
            self.answers.append((job["seq"], job["key"], [answer]))
        self.cal_job = None
        return [answer]

    # --- the loop -------------------------------------------------------------------------

    def _loop_timing(self, now: float) -> None:
        if self.last_tick_s is not None:
            missed = int((now - self.last_tick_s) / self.dt + 1e-6) - 1
            if missed > 0:
                self.counters.over += missed
        self.last_tick_s = now
        self.window_ticks += 1
        if now - self.window_start_s >= 1.0:
            self.loop_hz = self.window_ticks
            self.window_ticks = 0
            self.window_start_s = now

    def _failsafe(self, now: float) -> list[bytes]:
        """Passthrough with a quiet host: warn at half the watchdog, hold (stop_mode) at the
        watchdog, disarm (mode stop) at twice it."""
        if self.mode != "pass":
            return []
        seq = self.cycle & 0xFFFF
        wd = self.values["firmware.watchdog_ms"] / 1000.0
        gap = now - self.last_host_s
        out = []
        if not self.late_sent and gap > wd / 2:
            self.late_sent = True
            self.late += 1
            out.append(proto.encode("EVT", seq, "LATE", int(gap * 1000)))
        if not self.wdt_tripped and gap > wd:
            self.wdt_tripped = True
            self.counters.wdt += 1
            out.append(proto.encode("EVT", seq, "WDT"))
        if self.wdt_tripped and gap > 2 * wd:
            self.mode = "stop"
            out.append(proto.encode("EVT", seq, "DISARM"))
        return out

    def tick(self) -> list[bytes]:
        """One control period: read, decide, write the pins, run the body; frames to send."""
        now = self._clock()
        self._loop_timing(now)
        self.cycle += 1
        out = self._cal_step()
        sample = self.plant.read()
        brain_cmd = self.brain.update(sample, self.dt)
        armed = self.brain.armed
        if self._was_armed and not armed:
            self.counters.cut += 1
            out.append(proto.encode("EVT", self.cycle & 0xFFFF, "CUTOFF"))
        elif armed and not self._was_armed:
            out.append(proto.encode("EVT", self.cycle & 0xFFFF, "REARM"))
        self._was_armed = armed
        out += self._failsafe(now)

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
        if not self.plant.fallen:
            self.fallen_since = None
        elif self.fallen_since is None:
            self.fallen_since = now
        elif now - self.fallen_since > RESTAND_AFTER_S:
            self.plant.reset(0.0)
            self.fallen_since = None


__all__ = ["FIRMWARE_VERSION", "ParamError", "Robot"]
