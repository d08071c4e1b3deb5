"""The robot's serial protocol: frames, CRC, a streaming parser and the message types.

Pure code: no I/O, no clock. The robot (firmware/core/robot.cpp and wire.cpp), the fakebot
and the host client all speak it; docs/protocol.md is the specification. Over 400 lines
on purpose: the framing, the parser and every message type are the one specification the
firmware, the fakebot and the host are held to, and they change together.

A frame is one line of printable text::

    VERB SEQ ARG ARG ...*CRC\\n

- ``VERB`` is upper-case letters; ``SEQ`` is a decimal 0..65535. A reply echoes the SEQ of
  the request it answers; a frame the robot sends on its own carries its own counter.
- ``CRC`` is CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, no reflection, no final xor)
  of every byte before the ``*``, as four upper-case hex digits.
- A line longer than ``MAX_LINE`` bytes, a bad CRC or a malformed body is dropped and
  counted, never acted on. The parser never raises.

Numbers are written as C's ``%.6g`` writes them; the robot keeps 32-bit floats, so the
value in force after a write is ``quantize(value)``, and that is what it echoes.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass, field
from typing import cast

MAX_LINE = 120
"""Most bytes in a line, CRC and newline included; longer lines are dropped."""

BAUD = 115200

PROTOCOL_VERSION = 2
"""The protocol this code speaks: a host says it with ``HELLO s 2``; READY carries ``proto=``."""

HOST_VERBS = frozenset(
    {"HELLO", "GET", "SET", "LIST", "SAVE", "STOP", "MODE", "HB", "TEL", "STAT", "CAL", "C",
     "RESET", "RELOAD", "BEGIN", "PUT", "COMMIT", "ABORT"})
ROBOT_VERBS = frozenset(
    {"READY", "ACK", "NAK", "VAL", "PAR", "END", "STAT", "TEL", "RAW", "EVT", "RUN"})
MODES = ("stop", "tune", "pass")
KINDS = ("float", "int", "choice")


def crc16(data: bytes) -> int:
    """CRC-16/CCITT-FALSE; crc16(b"123456789") == 0x29B1."""
    crc = 0xFFFF
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) & 0xFFFF if crc & 0x8000 else (crc << 1) & 0xFFFF
    return crc


def fmt_num(x: float | int) -> str:
    """A number as the wire writes it: integers plainly, floats like C's %.6g."""
    if isinstance(x, bool):
        return "1" if x else "0"
    if isinstance(x, int):
        return str(x)
    if x == 0.0:
        return "0"
    return f"{x:.6g}"


def quantize(x: float) -> float:
    """The value a 32-bit float robot holds after being sent ``x`` (6 significant digits)."""
    (f32,) = struct.unpack("<f", struct.pack("<f", float(f"{x:.6g}")))
    return f32


def _pow10(e: int) -> float:
    r, b, k = 1.0, 10.0, abs(e)
    while k:
        if k & 1:
            r *= b
        b *= b
        k >>= 1
    return 1.0 / r if e < 0 else r


FLOAT_MAX = 3.4e38
"""The largest magnitude a written number may have (a 32-bit float holds up to 3.40282e38)."""


def parse_num(text: str) -> float | None:
    """A finite decimal number, or None: ``[+-]digits[.digits][(e|E)[+-]digits]``, at most 24
    characters, magnitude at most 3.4e38, and not so small that it needs an exponent below
    -45 (after the first 9 significant digits); zero in any spelling is zero. The firmware's
    ``parse_num`` (firmware/core/wire.cpp) follows the same rules."""
    n, end = 0, len(text)
    if not text or end > 24 or not text.isascii():
        return None
    if text[0] in "+-":
        n = 1
    mant = exp10 = digits = 0
    seen = False
    while n < end and text[n].isdigit():
        seen = True
        if digits < 9:
            mant = mant * 10 + int(text[n])
            digits += 1 if mant else 0
        else:
            exp10 += 1
        n += 1
    if n < end and text[n] == ".":
        n += 1
        while n < end and text[n].isdigit():
            seen = True
            if digits < 9:
                mant = mant * 10 + int(text[n])
                digits += 1 if mant else 0
                exp10 -= 1
            n += 1
    if not seen:
        return None
    if n < end and text[n] in "eE":
        n += 1
        eneg = n < end and text[n] == "-"
        if n < end and text[n] in "+-":
            n += 1
        if n >= end or not text[n].isdigit():
            return None
        e = 0
        while n < end and text[n].isdigit():
            if e < 1000:
                e = e * 10 + int(text[n])
            n += 1
        exp10 += -e if eneg else e
    if n != end:
        return None
    if mant == 0:
        return 0.0
    if exp10 > 38 + 9 or exp10 < -45 - 9 or mant * _pow10(exp10) > FLOAT_MAX:
        return None
    v = float(text)
    return v if math.isfinite(v) else None


def values_hash(values: list[float]) -> str:
    """The hash of the values in force that HB and ``END … LIST`` carry: FNV-1a (32 bit) of
    each value as a little-endian 32-bit float, in index order (a choice as its index, an
    integer as its float), written as eight upper-case hex digits."""
    h = 0x811C9DC5
    for b in struct.pack(f"<{len(values)}f", *values):
        h = ((h ^ b) * 0x01000193) & 0xFFFFFFFF
    return f"{h:08X}"


@dataclass(frozen=True, slots=True)
class Frame:
    """One checked line: its verb, sequence number and arguments."""

    verb: str
    seq: int
    args: tuple[str, ...] = ()

    def body(self) -> str:
        return " ".join((self.verb, str(self.seq), *self.args))


def encode(verb: str, seq: int, *args: object) -> bytes:
    """The framed line for a verb, a sequence number and arguments (numbers formatted)."""
    parts = [verb, str(seq & 0xFFFF)]
    for a in args:
        parts.append(fmt_num(a) if isinstance(a, int | float) else str(a))
    body = " ".join(parts).encode()
    return body + b"*%04X\n" % crc16(body)


def encode_frame(frame: Frame) -> bytes:
    return encode(frame.verb, frame.seq, *frame.args)


def frame_text(body: str) -> str:
    """Add the CRC to a hand-written body, for typing into a serial monitor."""
    raw = body.strip().encode()
    return f"{raw.decode()}*{crc16(raw):04X}"


@dataclass
class ParserStats:
    """Counters of what the parser has seen."""

    ok: int = 0
    crc: int = 0  # CRC missing or wrong
    long: int = 0  # line over MAX_LINE bytes
    bad: int = 0  # CRC right but the body is malformed

    @property
    def dropped(self) -> int:
        return self.crc + self.long + self.bad


def decode_line(line: bytes, ascii_only: bool = False) -> tuple[Frame | None, str]:
    """A frame from one line (without its newline), or (None, reason) with reason
    'crc', 'long' or 'bad'. Empty lines give (None, '').

    ``ascii_only``: a byte outside printable ASCII (0x20..0x7E) makes the line bad, as the
    robot reads the host's lines; the robot's own lines carry UTF-8 units (Ω, N·m/rad)."""
    if line.endswith(b"\r"):
        line = line[:-1]
    if not line:
        return None, ""
    if len(line) + 1 > MAX_LINE:
        return None, "long"
    star = line.rfind(b"*")
    if star < 0 or len(line) - star != 5:
        return None, "crc"
    if not all(c in b"0123456789ABCDEF" for c in line[star + 1:]):
        return None, "crc"  # upper-case hex only: a flipped case bit is damage too
    crc = int(line[star + 1:], 16)
    body = line[:star]
    if crc16(body) != crc:
        return None, "crc"
    if ascii_only and any(c < 0x20 or c > 0x7E for c in body):
        return None, "bad"
    try:
        text = body.decode("utf-8")
    except UnicodeDecodeError:
        return None, "bad"
    if any(ord(c) < 0x20 or c == "\x7f" for c in text):
        return None, "bad"
    parts = text.split(" ")
    if len(parts) < 2 or not parts[0].isascii() or not parts[0].isalpha() \
            or not parts[0].isupper():
        return None, "bad"
    seq_text = parts[1]
    if not seq_text.isascii() or not seq_text.isdigit() or len(seq_text) > 5 \
            or int(seq_text) > 0xFFFF or any(p == "" for p in parts[2:]):
        return None, "bad"
    return Frame(parts[0], int(seq_text), tuple(parts[2:])), ""


class LineParser:
    """Bytes in, frames out. Garbage is dropped and counted; it never raises.

    After an over-long line it skips to the next newline, so the frame that follows
    garbage is recovered.
    """

    def __init__(self, ascii_only: bool = False) -> None:
        self.stats = ParserStats()
        self.ascii_only = ascii_only
        self._buf = bytearray()
        self._overflow = False

    def feed(self, data: bytes) -> list[Frame]:
        out: list[Frame] = []
        start = 0
        while True:
            nl = data.find(b"\n", start)
            chunk = data[start:] if nl < 0 else data[start:nl]
            if not self._overflow:
                self._buf += chunk
                if len(self._buf) + 1 > MAX_LINE:
                    self._overflow = True
                    self._buf.clear()
            if nl < 0:
                return out
            if self._overflow:
                self.stats.long += 1
                self._overflow = False
            else:
                frame, why = decode_line(bytes(self._buf), self.ascii_only)
                if frame is not None:
                    self.stats.ok += 1
                    out.append(frame)
                elif why:
                    setattr(self.stats, why, getattr(self.stats, why) + 1)
            self._buf.clear()
            start = nl + 1


# --- Messages the robot sends -------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Ready:
    """The banner after reset (and the answer to HELLO)."""

    seq: int
    firmware: str
    schema: str
    boot_id: int
    rate_hz: int
    n_params: int
    protocol: int = 1  # no proto= in the banner: a robot of protocol 1
    eeprom: str = ""  # ee=: ok, or why the stored image was not used


@dataclass(frozen=True, slots=True)
class Ack:
    """A request done. For a parameter write, ``what`` is its name and ``args[0]`` the value
    now in force."""

    seq: int
    what: str
    args: tuple[str, ...] = ()

    @property
    def value(self) -> str:
        return self.args[0] if self.args else ""


@dataclass(frozen=True, slots=True)
class Nak:
    """A request refused: nothing changed. For a parameter, the bounds and the value in force.

    reason: unknown, value, range, choice, conflict, mode, busy, missing, verb, args,
    version, order, eeprom.
    """

    seq: int
    what: str
    reason: str
    lo: str = ""
    hi: str = ""
    unit: str = ""
    current: str = ""


@dataclass(frozen=True, slots=True)
class ParamLine:
    """One parameter (VAL answers GET, PAR is one line of LIST)."""

    seq: int
    index: int
    name: str
    kind: str  # float, int or choice
    value: str
    lo: str
    hi: str
    unit: str  # for a choice: the choices joined by '|'
    listed: bool = False


@dataclass(frozen=True, slots=True)
class End:
    seq: int
    what: str
    count: int
    hash: str = ""


@dataclass(frozen=True, slots=True)
class Progress:
    """A long request under way (RUN): ``done`` of ``total`` steps; its answer follows."""

    seq: int
    what: str
    done: int
    total: int


@dataclass(frozen=True, slots=True)
class Stat:
    seq: int
    counters: dict[str, int] = field(default_factory=dict)


@dataclass(frozen=True, slots=True)
class Telemetry:
    """Tune mode, at the rate asked with TEL: the robot's own state."""

    cycle: int
    t_ms: int
    lean_deg: float
    lean_rate_deg_s: float
    wheel_speed_rad_s: float
    torque_nm: float
    in1: int
    in2: int
    pwm: int
    armed: bool
    mode: str


@dataclass(frozen=True, slots=True)
class RawFrame:
    """Passthrough, every loop: the registers read, and the pins in force."""

    cycle: int
    accel: tuple[int, int, int]
    gyro: tuple[int, int, int]
    mag: tuple[int, int, int]
    encoder_count: int
    in1: int
    in2: int
    pwm: int
    flags: int  # bit 0 armed, bit 1 watchdog tripped

    @property
    def armed(self) -> bool:
        """The robot's safety lets the motor run (flags bit 0)."""
        return bool(self.flags & 1)

    @property
    def watchdog(self) -> bool:
        """The robot's watchdog has tripped and holds the wheel stopped (flags bit 1)."""
        return bool(self.flags & 2)


@dataclass(frozen=True, slots=True)
class Event:
    seq: int
    what: str
    args: tuple[str, ...] = ()


Message = Ready | Ack | Nak | ParamLine | End | Stat | Telemetry | RawFrame | Event | Progress


def _kv(args: tuple[str, ...]) -> dict[str, str]:
    out = {}
    for a in args:
        k, sep, v = a.partition("=")
        if sep:
            out[k] = v
    return out


def _ints(args: tuple[str, ...], n: int) -> list[int] | None:
    if len(args) != n:
        return None
    out = []
    for a in args:
        if not a.lstrip("-").isdigit() or not a.isascii() or len(a) > 11:
            return None
        out.append(int(a))
    return out


def message(frame: Frame) -> Message | None:
    """The typed message a robot frame carries, or None if it is not one."""
    v, s, a = frame.verb, frame.seq, frame.args
    try:
        if v == "READY":
            kv = _kv(a)
            return Ready(s, kv["fw"], kv["schema"], int(kv["boot"]), int(kv["rate"]), int(kv["n"]),
                         int(kv.get("proto", "1")), kv.get("ee", ""))
        if v == "ACK" and a:
            return Ack(s, a[0], a[1:])
        if v == "NAK" and len(a) >= 2:
            rest = [*a[2:], "", "", "", ""]
            return Nak(s, a[0], a[1], rest[0], rest[1], rest[2], rest[3])
        if v in ("VAL", "PAR") and len(a) == 7 and a[0].isdigit() and a[2] in KINDS:
            return ParamLine(s, int(a[0]), a[1], a[2], a[3], a[4], a[5], a[6], listed=v == "PAR")
        if v == "END" and len(a) in (2, 3):
            return End(s, a[0], int(a[1]), a[2] if len(a) == 3 else "")
        if v == "RUN" and len(a) == 3 and a[1].isdigit() and a[2].isdigit():
            return Progress(s, a[0], int(a[1]), int(a[2]))
        if v == "STAT":
            return Stat(s, {k: int(x) for k, x in _kv(a).items()})
        if v == "TEL" and len(a) == 10:
            nums = [parse_num(x) for x in a[1:5]]
            ints = _ints(a[5:9], 4)
            if None in nums or ints is None or not a[0].isdigit() or a[9] not in MODES:
                return None
            f = cast(list[float], nums)  # None is not among them (just above)
            return Telemetry(s, int(a[0]), f[0], f[1], f[2], f[3], ints[0], ints[1], ints[2],
                             bool(ints[3]), a[9])
        if v == "RAW":
            n = _ints(a, 14)
            if n is None:
                return None
            return RawFrame(s, (n[0], n[1], n[2]), (n[3], n[4], n[5]), (n[6], n[7], n[8]),
                            n[9], n[10], n[11], n[12], n[13])
        if v == "EVT" and a:
            return Event(s, a[0], a[1:])
    except (KeyError, ValueError):
        return None
    return None


def main(argv: list[str] | None = None) -> int:
    """``python -m app.robot.protocol 'GET 1 controller.kp_nm_rad'`` prints the framed line."""
    import sys

    args = sys.argv[1:] if argv is None else argv
    if not args:
        print("usage: python -m app.robot.protocol 'VERB SEQ ARGS...'", file=sys.stderr)
        return 2
    print(frame_text(" ".join(args)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
