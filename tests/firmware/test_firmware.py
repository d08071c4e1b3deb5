"""The firmware builds for the ATmega32U4 and fits; its limits header is the schema's; and
its protocol handler answers exactly as fakebot does."""

from __future__ import annotations

import random
import re
import shutil
import subprocess

from conftest import FIRMWARE

from app.core.params import LabParams
from app.robot import gen_limits
from app.robot import protocol as proto
from app.robot.fakebot import Robot

FLASH_MAX, RAM_MAX = 28672, 2560


def test_limits_header_is_generated_from_the_schema():
    committed = gen_limits.HEADER_PATH.read_text()
    assert committed == gen_limits.render(), "run: python -m app.robot.gen_limits"


def test_limits_header_would_catch_a_drifted_bound():
    from dataclasses import replace

    from app.robot.table import robot_fields

    table = robot_fields()
    kp = next(i for i, f in enumerate(table) if f.name == "controller.kp_nm_rad")
    table[kp] = replace(table[kp], info=replace(table[kp].info, hi=11.0))
    assert gen_limits.render(table) != gen_limits.HEADER_PATH.read_text()


def test_builds_for_the_atmega32u4_and_fits_the_micro(tmp_path):
    assert shutil.which("avr-gcc"), "gcc-avr is needed (python3 dev.py test installs it)"
    out = subprocess.run(["bash", str(FIRMWARE / "build.sh")], capture_output=True, text=True,
                         env={"OUT": str(tmp_path), "PATH": "/usr/bin:/bin"}, timeout=300)
    assert out.returncode == 0, out.stdout + out.stderr
    flash = int(re.search(r"flash: (\d+) of", out.stdout).group(1))
    ram = int(re.search(r"ram:\s+(\d+) of", out.stdout).group(1))
    assert 4000 < flash <= FLASH_MAX
    assert 200 < ram <= RAM_MAX - 512
    assert (tmp_path / "bikelab.hex").stat().st_size > 0


# Requests whose answers depend on nothing but the parameter table and the handler's rules.
PARITY_SCRIPT = [
    ("GET", "controller.kp_nm_rad"),  # before HELLO: refused (version)
    ("HELLO", "1"),
    ("HELLO", "2"),
    ("GET", "controller.kp_nm_rad"),
    ("GET", "estimator.kind"),
    ("GET", "no.such"),
    ("GET",),
    ("SET", "controller.kp_nm_rad", "2.123456789"),
    ("SET", "controller.kp_nm_rad", "11"),
    ("SET", "controller.kp_nm_rad", "nan"),
    ("SET", "controller.kp_nm_rad", "1e999"),
    ("SET", "controller.kw_nm_s_rad", "-0.00123"),
    ("SET", "controller.kind", "lqr"),
    ("SET", "controller.kind", "seed"),
    ("SET", "sensors.encoder.counts_per_rev", "400.5"),
    ("SET", "sensors.encoder.counts_per_rev", "512"),
    ("SET", "safety.rearm_deg", "30"),
    ("SET", "safety.tilt_cutoff_deg", "1.5"),
    ("SET", "safety.rearm_deg", "24.5"),
    ("SET", "firmware.stop_mode", "brake"),
    ("SET", "firmware.watchdog_ms", "5"),
    ("SET", "estimator.complementary_alpha", "0.99995"),
    ("SET", "estimator.accel_calibration", "nominal"),
    ("SET", "controller.kp_nm_rad"),
    ("LIST",),
    ("MODE", "fly"),
    ("MODE", "stop"),
    ("TEL", "33"),
    ("TEL", "500"),
    ("C", "1", "0", "100"),
    ("MODE", "pass"),
    ("C", "1", "1", "256"),
    ("C", "2", "0", "10"),
    ("C", "1", "0", "x"),
    ("C", "1", "0", "200"),
    ("STOP",),
    ("CAL", "ACC", "DONE"),
    ("CAL", "ACC", "sideways"),
    ("FLY", "1"),
    ("GET", "8"),
    ("GET", "28"),
    ("GET", "08"),
    ("SET", "8", "3.25"),
    ("PUT", "controller.kp_nm_rad", "1"),
    ("COMMIT", "1"),
    ("BEGIN",),
    ("PUT", "safety.tilt_cutoff_deg", "1.5"),
    ("PUT", "safety.rearm_deg", "1"),
    ("PUT", "no.such", "1"),
    ("PUT", "controller.kp_nm_rad", "11"),
    ("PUT", "firmware.stop_mode"),
    ("COMMIT", "3"),
    ("COMMIT", "x"),
    ("COMMIT", "2"),
    ("BEGIN",),
    ("PUT", "safety.rearm_deg", "1.4"),
    ("PUT", "safety.tilt_cutoff_deg", "1.2"),
    ("COMMIT", "2"),
    ("ABORT",),
    ("RELOAD",),
    ("RESET",),
    ("CAL", "GYRO"),
    ("CAL", "ACC", "x_up"),
    ("STAT",),
    ("SAVE",),
    ("RELOAD",),
    ("HELLO",),
]


def test_core_answers_exactly_as_fakebot(run_script):
    robot = Robot(LabParams(), boot_s=0.0)
    expected: list[str] = []
    lines: list[str] = []
    for seq, (verb, *args) in enumerate(PARITY_SCRIPT, start=1):
        frame = proto.encode(verb, seq, *args)
        lines.append("L " + frame.decode().rstrip("\n"))
        for reply in robot.receive(proto.decode_line(frame.rstrip(b"\n"))[0]):
            expected.append(reply.decode().rstrip("\n"))
    got = [ln[2:] for ln in run_script(lines) if ln.startswith("> ")]
    assert got == expected


def test_core_drops_garbage_and_recovers(run_script):
    """Random bytes, bit-flipped and truncated writes: nothing applied, later lines answered."""
    rng = random.Random(4)
    set_line = proto.encode("SET", 1, "controller.kp_nm_rad", 7.5)
    hex_lines = []
    for _ in range(200):
        junk = bytes(rng.randrange(256) for _ in range(rng.randrange(1, 150)))
        flipped = bytearray(set_line)
        for i in rng.sample(range(len(flipped) - 1), rng.randrange(1, 4)):
            flipped[i] ^= 1 << rng.randrange(8)
        cut = set_line[: rng.randrange(1, len(set_line) - 1)]
        hex_lines.append("X " + (junk + b"\n" + bytes(flipped) + cut + b"\n").hex())
    out = run_script(["L " + proto.encode("HELLO", 1, 2).decode().strip(), *hex_lines,
                      "L " + proto.encode("GET", 2, "controller.kp_nm_rad").decode().strip(),
                      "L " + proto.encode("STAT", 3).decode().strip()])
    replies = [ln[2:] for ln in out if ln.startswith("> ")]
    # Junk that happens to form a frame is answered (with a NAK); the write never lands.
    val = next(r for r in replies if r.startswith("VAL 2 "))
    assert val.split()[5] == proto.fmt_num(LabParams().controller.kp_nm_rad)
    stat = proto.message(proto.decode_line(replies[-1].encode())[0])
    assert stat.counters["crc"] >= 200
