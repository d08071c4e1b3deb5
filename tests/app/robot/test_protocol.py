"""The wire format: CRC, framing, numbers, and a streaming parser that survives garbage."""

from __future__ import annotations

import random

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from app.core.params import LabParams
from app.robot import protocol as proto
from app.robot.fakebot import Robot

VALID = [
    proto.encode("SET", 7, "controller.kp_nm_rad", 2.5),
    proto.encode("GET", 8, "safety.rearm_deg"),
    proto.encode("ACK", 9, "controller.kd_nm_s_rad", 0.31),
    proto.encode("PAR", 10, "motor.resistance_ohm", 2.18, 0.2, 20, "Ω"),
    proto.encode("LIST", 65535),
]


def test_crc16_is_ccitt_false():
    assert proto.crc16(b"123456789") == 0x29B1


def test_encode_decode_round_trip():
    line = proto.encode("SET", 42, "controller.kp_nm_rad", 2.5)
    assert line == b"SET 42 controller.kp_nm_rad 2.5*%04X\n" % proto.crc16(b"SET 42 controller.kp_nm_rad 2.5")
    frame, why = proto.decode_line(line.rstrip(b"\n"))
    assert why == "" and frame == proto.Frame("SET", 42, ("controller.kp_nm_rad", "2.5"))


def test_frame_text_helper_for_serial_monitors():
    assert proto.frame_text("LIST 1") == f"LIST 1*{proto.crc16(b'LIST 1'):04X}"


def test_malformed_lines_are_classified():
    good = proto.encode("GET", 1, "x").rstrip(b"\n")
    assert proto.decode_line(good[:-1])[1] == "crc"  # truncated CRC
    assert proto.decode_line(good.replace(b"GET", b"GEt"))[1] == "crc"
    body = b"get 1 x"
    assert proto.decode_line(body + b"*%04X" % proto.crc16(body))[1] == "bad"  # lower-case verb
    body = b"GET 70000 x"
    assert proto.decode_line(body + b"*%04X" % proto.crc16(body))[1] == "bad"  # seq too big
    body = b"GET 1  x"
    assert proto.decode_line(body + b"*%04X" % proto.crc16(body))[1] == "bad"  # empty argument
    assert proto.decode_line(b"A" * 200)[1] == "long"


def test_numbers_quantize_to_what_the_robot_echoes():
    for x in (1.6, 0.0016, -0.05, 123456.7, 8e-5, 0.9999, 2.96):
        q = proto.quantize(x)
        assert proto.quantize(float(proto.fmt_num(q))) == q
        assert proto.fmt_num(q) == f"{x:.6g}"
    for bad in ("nan", "inf", "-inf", "1e999", "0x10", "", "1,5", "١"):
        assert proto.parse_num(bad) is None


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=600))
def test_parser_never_raises_on_random_bytes(data):
    parser = proto.LineParser()
    for chunk in (data[: len(data) // 2], data[len(data) // 2:]):
        for frame in parser.feed(chunk):
            # Anything that comes out passed its CRC and is well formed.
            assert frame.verb.isupper() and 0 <= frame.seq <= 0xFFFF


@settings(max_examples=300, deadline=None)
@given(st.lists(st.tuples(st.binary(max_size=150), st.sampled_from(VALID)), min_size=1, max_size=6),
       st.integers(1, 7))
def test_valid_lines_spliced_into_garbage_are_recovered(pieces, chunk):
    """Garbage then a newline then a valid line: the valid line always comes out intact."""
    stream = b"".join(g + b"\n" + v for g, v in pieces)
    parser = proto.LineParser()
    frames = []
    for i in range(0, len(stream), chunk):
        frames += parser.feed(stream[i:i + chunk])
    decoded = [proto.decode_line(v.rstrip(b"\n"))[0] for _, v in pieces]
    # Every valid line is recovered, in order; garbage rarely forms a frame, and if it
    # does it passed a CRC-16 check (so it is exactly what some sender framed).
    it = iter(frames)
    for want in decoded:
        assert any(f == want for f in it)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.integers(0, 10**6), st.integers(1, 3), st.integers(1, 40))
def test_bit_flipped_writes_are_never_applied(seed, flips, cut):
    """Up to three flipped bits (CRC-16/CCITT catches them all) or a truncation: no change."""
    rng = random.Random(seed)
    line = bytearray(proto.encode("SET", 5, "controller.kp_nm_rad", 7.25))
    for i in rng.sample(range(len(line) - 1), flips):
        line[i] ^= 1 << rng.randrange(8)
    truncated = bytes(proto.encode("SET", 6, "controller.kp_nm_rad", 8.5)[:-cut - 1]) + b"\n"
    parser = proto.LineParser()
    frames = parser.feed(bytes(line) + b"\n" + truncated)
    assert frames == []
    assert parser.stats.dropped >= 1
    recovered = parser.feed(VALID[1])
    assert len(recovered) == 1


_ROBOT = None


def _robot() -> Robot:
    global _ROBOT
    if _ROBOT is None:
        _ROBOT = Robot(LabParams(), boot_s=0.0)
    return _ROBOT


@settings(max_examples=150, deadline=None)
@given(st.binary(max_size=300))
def test_robot_handler_never_raises_and_garbage_changes_nothing(data):
    robot = _robot()
    robot.receive(proto.Frame("HELLO", 1, ("2",)))
    before = dict(robot.values)
    parser = proto.LineParser(ascii_only=True)
    for frame in parser.feed(data + b"\n"):
        robot.receive(frame)
    assert robot.values == before


def test_typed_messages():
    m = proto.message(proto.decode_line(proto.encode(
        "NAK", 3, "controller.kp_nm_rad", "range", 0, 10, "N·m/rad", 2.96).rstrip(b"\n"))[0])
    assert m == proto.Nak(3, "controller.kp_nm_rad", "range", "0", "10", "N·m/rad", "2.96")
    raw = proto.encode("RAW", 4, 1, 2, 256, -3, 4, 5, 100, 200, 300, -12345, 1, 0, 200, 1)
    m = proto.message(proto.decode_line(raw.rstrip(b"\n"))[0])
    assert isinstance(m, proto.RawFrame) and m.encoder_count == -12345 and m.pwm == 200
    assert proto.message(proto.Frame("RAW", 1, ("x",))) is None
    assert proto.message(proto.Frame("TEL", 1, ("1",) * 10)) is None  # bad mode field


def test_numbers_the_firmware_refuses_are_refused():
    """The firmware's rules (wire.cpp parse_num): 32-bit range, 24 characters, no underflow
    past the exponent range; zero in any spelling is zero."""
    for bad in ("3.5e38", "1e39", "-1e39", "1e-999", "1" * 25, "1e", "+", ".", "1.2.3", " 1"):
        assert proto.parse_num(bad) is None, bad
    assert proto.parse_num("0e-999") == 0.0
    assert proto.parse_num("1" * 24) == float("1" * 24)
    assert proto.parse_num("-0.05") == -0.05 and proto.parse_num("5.") == 5.0


def test_the_robot_reads_host_lines_as_printable_ascii_only():
    body = "SET 1 controller.kp_nm_rad 2é".encode()
    line = body + b"*%04X" % proto.crc16(body)
    assert proto.decode_line(line)[0] is not None  # a robot's line may carry UTF-8 units
    assert proto.decode_line(line, ascii_only=True) == (None, "bad")
    parser = proto.LineParser(ascii_only=True)
    assert parser.feed(line + b"\n") == [] and parser.stats.bad == 1


def test_values_hash_is_fnv1a_of_the_float32_values():
    # FNV-1a 32 of the 4 bytes of 1.0f (00 00 80 3F), computed by hand.
    h = 0x811C9DC5
    for b in (0x00, 0x00, 0x80, 0x3F):
        h = ((h ^ b) * 0x01000193) & 0xFFFFFFFF
    assert proto.values_hash([1.0]) == f"{h:08X}"
    robot = _robot()
    assert robot.values_hash() == proto.values_hash(
        [robot._as_float(f, robot.values[f.name]) for f in robot.table])


def test_v2_messages_parse():
    par = proto.encode("PAR", 7, 8, "controller.kp_nm_rad", "float", 2.96, 0, 10, "N·m/rad")
    m = proto.message(proto.decode_line(par.rstrip(b"\n"))[0])
    assert m == proto.ParamLine(7, 8, "controller.kp_nm_rad", "float", "2.96", "0", "10",
                                "N·m/rad", listed=True)
    m = proto.message(proto.Frame("RUN", 9, ("CAL", "40", "400")))
    assert m == proto.Progress(9, "CAL", 40, 400)
    m = proto.message(proto.Frame("END", 7, ("LIST", "28", "0123ABCD")))
    assert m == proto.End(7, "LIST", 28, "0123ABCD")
    ready = proto.message(proto.Frame("READY", 0, ("fw=0.1.0", "schema=x", "boot=3", "rate=200",
                                                   "n=28")))
    assert ready.protocol == 1  # an old robot: no proto=
