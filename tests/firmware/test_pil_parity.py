"""Parity: the same protocol lines sent to `bikelab fakebot`'s firmware model and to the
firmware's own binary on the emulated board give byte-identical answers.

Lines from a seed (10,000 with BIKELAB_PARITY_LINES=10000; 2,000 in the suite): every
host verb with good and bad arguments, numbers at the edges of float32 and of the wire
format, random bytes, lines with bits flipped, non-ASCII bytes and over-long lines. Each
goes to both robots; the answers to it (the lines that carry its sequence number) are
compared byte for byte. Unsolicited lines (TEL, RAW, EVT) and what depends on time or on
the body alone (HB's uptime and loop rate, STAT's overruns and cutoffs) are left out.

A few classes of line are known to differ; KNOWN lists them with the reason, and each must
still differ at least once (a fixed class fails the test until it is removed from KNOWN).
"""

from __future__ import annotations

import os
import random
import re
from collections import Counter

import pytest
from conftest import load_pil

from app.core.params import LabParams
from app.robot import protocol as proto
from app.robot.fakebot.firmware import Robot
from app.robot.table import robot_fields

# 2,000 in the suite (about 2 minutes on an idle machine); BIKELAB_PARITY_LINES=10000 for
# the full set.
N_LINES = int(os.environ.get("BIKELAB_PARITY_LINES", 2000))
SEED = 20261215
ANSWERS = {"ACK", "NAK", "VAL", "PAR", "END", "READY", "STAT", "RUN"}

# class -> why it differs (robot model or firmware); empty when the two agree everywhere.
KNOWN: dict[str, str] = {
    "CAL results": "the gyro bias is each body's own noise (a blank EEPROM gives both the "
                   "nominal 256 counts/g and no accelerometer bias)",
}


def _numbers(rng: random.Random) -> str:
    pick = rng.randrange(12)
    if pick == 0:
        return rng.choice(["1e-999", "1e999", "nan", "inf", "-0", "0x10", "1e", ".5", "5.",
                           "+1", "--1", "1e+38", "3.4e38", "3.5e38", "1e-45", "1e-46", ""])
    if pick == 1:
        return repr(rng.uniform(-1e6, 1e6))
    if pick == 2:
        return f"{10 ** rng.uniform(-8, 8):.9g}"
    if pick == 3:
        return str(rng.randrange(-100000, 100000))
    if pick == 4:  # float32 rounding at the 6th digit
        return f"{rng.uniform(0, 10):.7f}"
    return f"{rng.uniform(-20, 20):.{rng.randrange(0, 8)}f}"


def _lines(rng: random.Random, n: int) -> list[bytes]:
    fields = robot_fields()
    names = [f.name for f in fields]
    out: list[bytes] = [proto.encode("HELLO", 1, proto.PROTOCOL_VERSION)]
    seq = 1
    verbs = sorted(proto.HOST_VERBS)
    while len(out) < n:
        seq = seq % 65000 + 1
        kind = rng.randrange(10)
        if kind <= 5:  # a well-framed line of a known verb, good or bad arguments
            verb = rng.choice(verbs)
            if verb in ("RESET", "RELOAD") and rng.random() < 0.9:
                verb = "GET"  # a reset reboots the robot (2 s of gyro calibration): keep a few
            name = rng.choice([*names, str(rng.randrange(40)), "no.such", "07"])
            f = next((x for x in fields if x.name == name), None)
            if verb in ("SET", "PUT"):
                value = rng.choice(f.choices) if (f and f.kind == "choice" and rng.random() < .6) \
                    else _numbers(rng)
                args = [name, value] if rng.random() < 0.9 else [name]
            elif verb == "GET":
                args = [name] if rng.random() < 0.9 else []
            elif verb == "MODE":
                args = [rng.choice(["stop", "tune", "pass", "fly", ""])]
            elif verb == "TEL":
                args = [rng.choice(["0", "0", "10", "100", "101", "-1", "x", _numbers(rng)])]
            elif verb == "C":
                args = [rng.choice(["0", "1", "2"]), rng.choice(["0", "1"]),
                        rng.choice(["0", "100", "255", "256", "x", "-1", _numbers(rng)])]
            elif verb == "CAL":
                args = rng.choice([["SHOW"], ["ACC", "DONE"], ["ACC", "sideways"], ["GYRO"],
                                   ["ACC", "z_up"], ["X"], []])
            elif verb == "HELLO":
                args = [rng.choice(["2", "2", "1", "3", ""])]
            else:
                args = [] if rng.random() < 0.8 else [_numbers(rng)]
            args = [a for a in args if a != ""]
            out.append(proto.encode(verb, seq, *args))
        elif kind == 6:  # unknown or malformed verb, framed
            verb = rng.choice(["FLY", "get", "G3T", "X", "ACKK", "READY"])
            out.append(proto.encode(verb, seq, *([_numbers(rng)] if rng.random() < .5 else [])))
        elif kind == 7:  # random bytes
            out.append(bytes(rng.randrange(256) for _ in range(rng.randrange(1, 60))) + b"\n")
        elif kind == 8:  # a good line with bits flipped
            line = bytearray(proto.encode("GET", seq, rng.choice(names)))
            for i in rng.sample(range(len(line) - 1), rng.randrange(1, 3)):
                line[i] ^= 1 << rng.randrange(8)
            out.append(bytes(line))
        else:  # non-ASCII in a framed body, or an over-long line
            if rng.random() < 0.5:
                body = f"SET {seq} controller.kp_nm_rad 2.5".encode() + bytes([rng.randrange(128, 256)])
                out.append(body + b"*%04X\n" % proto.crc16(body))
            else:
                out.append(proto.encode("SET", seq, "controller.kp_nm_rad", "1" * rng.randrange(110, 140)))
    return out[:n]


class FakeLink:
    """fakebot's robot behind its line parser, as FakeBot drives it."""

    def __init__(self) -> None:
        self.now_s = 0.0  # the emulated board's time: both watchdogs count the same silence
        self.robot = Robot(LabParams(), seed=0, boot_s=0.0, clock=lambda: self.now_s)
        self.parser = proto.LineParser(ascii_only=True)

    def feed(self, data: bytes) -> list[bytes]:
        robot, st = self.robot, self.parser.stats
        crc0, long0, bad0 = st.crc, st.long, st.bad
        frames = self.parser.feed(data)
        robot.counters.crc += st.crc - crc0
        robot.counters.long += st.long - long0
        robot.counters.bad += st.bad - bad0
        out: list[bytes] = []
        for f in frames:
            out += robot.receive(f)
        return out

    def tick(self) -> list[bytes]:
        return self.robot.tick()


# What depends on time or on the body rather than on the lines: uptime, loop rate and
# overruns, and tilt cutoffs (fakebot's body runs; the emulated one is held still).
_TIME_FIELDS = re.compile(rb" (up|hz|loop|over|cut)=\d+")
_HASH = re.compile(rb"\b[0-9A-F]{8}\b")


def _answers(lines: list[bytes], seq: int | None) -> list[bytes]:
    out = []
    for ln in lines:
        frame, _ = proto.decode_line(ln.rstrip(b"\n"))
        if frame is None or frame.verb not in ANSWERS or seq is None or frame.seq != seq:
            continue
        body = ln.rstrip(b"\n").rsplit(b"*", 1)[0]
        out.append(_TIME_FIELDS.sub(rb" \1=*", body))
    return out


def _seq_of(line: bytes) -> tuple[int | None, str]:
    frame, _ = proto.decode_line(line.rstrip(b"\n"), ascii_only=True)
    if frame is None:
        return None, "garbage"
    return frame.seq, frame.verb


def _classify(line: bytes, verb: str, fake: list[bytes], firm: list[bytes]) -> str:
    if verb == "garbage":
        return "garbage"
    if [_HASH.sub(b"#", x) for x in fake] == [_HASH.sub(b"#", x) for x in firm]:
        return "values hash"
    if verb == "CAL" and (b"ACK" in b"".join(fake) or b"ACK" in b"".join(firm)):
        return "CAL results"
    text = line.decode("latin-1")
    if any(c > "\x7e" for c in text):
        return "non-ASCII"
    if len(line) > proto.MAX_LINE:
        return "over-long"
    if verb in ("SET", "PUT") and re.search(r"e-?\d{3}", text):
        return f"{verb} exponent"
    return verb


def _split(data: bytes) -> list[bytes]:
    return [ln + b"\n" for ln in data.split(b"\n") if ln]


@pytest.mark.timeout(3600)
def test_fakebot_and_the_flashed_binary_answer_alike():
    pil = load_pil()
    rng = random.Random(SEED)
    lines = _lines(rng, N_LINES)
    fake = FakeLink()
    fake.feed(proto.encode("HELLO", 1, proto.PROTOCOL_VERSION))  # the harness's handshake
    # Both start from a blank EEPROM, as a robot fresh from the flasher.
    bike = pil.PilBike(seed=0, telemetry_hz=0, keep_raw=True, eeprom=b"\xff" * 1024)
    bike.take_raw()
    differ: Counter[str] = Counter()
    examples: dict[str, tuple[bytes, list[bytes], list[bytes]]] = {}
    try:
        for line in lines:
            seq, verb = _seq_of(line)
            got_fake = fake.feed(line)
            bike.board.write(line)
            raw = b""
            ms = quiet = 0
            cal = verb == "CAL"
            while True:
                bike.hold(1)
                fake.now_s += 0.001
                ms += 1
                data = bike.take_raw()
                raw += data
                quiet = 0 if data or bike.board.rx_pending else quiet + 1
                if ms % 5 == 0:
                    got_fake += fake.tick()
                done = not bike.board.rx_pending and quiet >= 6  # over a control period
                if done and b"ACK %d RESET" % (seq or 0) in raw and b"READY 0 " not in raw:
                    done = ms > 6000  # rebooting: wait for the banner
                if cal and seq is not None:  # a calibration answers after its samples
                    done = done and (any(a.split(b" ")[0] in (b"ACK", b"NAK")
                                         for a in _answers(_split(raw), seq))
                                     or ms > 3000)
                if done:
                    break
            a, b = _answers(got_fake, seq), _answers(_split(raw), seq)
            if a != b:
                cls = _classify(line, verb, a, b)
                differ[cls] += 1
                if len(a) == len(b):  # show the lines that differ, not a whole LIST
                    pairs = [(x, y) for x, y in zip(a, b, strict=True) if x != y]
                    a, b = [x for x, _ in pairs], [y for _, y in pairs]
                examples.setdefault(cls, (line, a, b))
    finally:
        bike.close()
    report = "\n".join(f"{cls}: {n} lines, e.g. {examples[cls][0]!r}\n  fakebot  {examples[cls][1]!r}"
                       f"\n  firmware {examples[cls][2]!r}" for cls, n in differ.most_common())
    unknown = {c for c in differ if c not in KNOWN}
    assert not unknown, f"{sum(differ.values())} of {len(lines)} lines differ:\n{report}"
    stale = set(KNOWN) - set(differ)
    assert not stale, f"these classes agree now; take them out of KNOWN: {sorted(stale)}"
