"""fakebot's robot model and the firmware's host-compiled core answer random requests of
every verb byte for byte alike: names and indices, numbers of every spelling (overflow,
underflow, too long), transactions, calibrations under way, and repeats of earlier lines
(answered from memory, or run again, the same way on both). Left out: HB (it carries the
uptime) and CAL SHOW (the calibration in force is the body's own)."""

from __future__ import annotations

import random

from app.core.params import LabParams
from app.robot import protocol as proto
from app.robot.fakebot import Robot
from app.robot.table import robot_fields

NAMES = [f.name for f in robot_fields()]
WORDS = ["x_up", "z_down", "GYRO", "ACC", "DONE", "SHOW", "stop", "tune", "pass", "brake",
         "coast", "pid", "seed", "lqr", "complementary", "nominal", "2", "1", "0", "08", "27",
         "28", "no.such"]


def _number(rng: random.Random) -> str:
    kind = rng.randrange(8)
    if kind == 0:
        return rng.choice(["3.5e38", "1e39", "-1e39", "1e-999", "0e-999", "1e-50", "3.4e38",
                           "9" * 25, "1" * 24, ".5", "5.", "-0", "+7", "1e", "nan", "0x10"])
    if kind == 1:
        return str(rng.randrange(-5, 12000))
    x = rng.uniform(-2, 2) * 10 ** rng.randrange(-6, 5)
    return rng.choice([f"{x:.6g}", f"{x:.9g}", f"{x:.3e}", repr(x)[:24]])


def _line(rng: random.Random, seq: int) -> bytes:
    verb = rng.choice([*sorted(proto.HOST_VERBS - {"HB"}), "FLY"])
    args: list[str] = []
    if verb in ("SET", "PUT", "GET"):
        args.append(rng.choice(NAMES) if rng.random() < 0.7 else str(rng.randrange(30)))
        if verb != "GET" or rng.random() < 0.1:
            args.append(_number(rng) if rng.random() < 0.7 else rng.choice(WORDS))
    elif verb in ("CAL", "MODE", "TEL", "COMMIT", "HELLO", "C"):
        n = {"C": 3, "CAL": rng.choice([1, 2])}.get(verb, 1)
        if rng.random() < 0.1:
            n = rng.randrange(4)
        args = [rng.choice(WORDS) if rng.random() < 0.6 else _number(rng) for _ in range(n)]
        if verb == "MODE" and rng.random() < 0.5:
            args = [rng.choice(["stop", "tune", "pass"])]
        if verb == "COMMIT" and rng.random() < 0.5:
            args = [str(rng.randrange(4))]
        if verb == "HELLO" and rng.random() < 0.7:
            args = ["2"]
        if verb == "CAL" and args == ["SHOW"]:  # the calibration in force: the body's own
            args = ["SHOW", "x"]
    return proto.encode(verb, seq, *args)


def test_random_requests_get_byte_identical_answers(run_script):
    rng = random.Random(15)
    robot = Robot(LabParams(), boot_s=0.0)
    sent: list[bytes] = [proto.encode("HELLO", 1, 2)]
    for seq in range(2, 3000):
        if rng.random() < 0.1 and len(sent) > 3:
            sent.append(rng.choice(sent[-4:]))  # a repeat: same number, same CRC
        else:
            sent.append(_line(rng, seq))
        if seq % 500 == 0:
            sent.append(proto.encode("STAT", seq))
    expected: list[str] = []
    for line in sent:
        frame, _ = proto.decode_line(line.rstrip(b"\n"), ascii_only=True)
        assert frame is not None
        expected += [r.decode().rstrip("\n") for r in robot.receive(frame)]
    got = [ln[2:] for ln in run_script(["L " + x.decode().rstrip("\n") for x in sent])
           if ln.startswith("> ")]
    for k, (a, b) in enumerate(zip(got, expected, strict=False)):
        assert a == b, f"answer {k}: firmware {a!r}, fakebot {b!r}"
    assert len(got) == len(expected)
    assert sum(x.startswith("ACK") for x in expected) > 300  # it is not all refusals
