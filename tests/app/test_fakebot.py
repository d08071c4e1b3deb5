"""The host client against fakebot on real pseudo-terminals and sockets: write semantics,
retries, stale replies, resets, the watchdog and the tilt cutoff."""

from __future__ import annotations

import os
import subprocess
import sys
import time

import pytest
import serial
from conftest import wait_for

from app.robot import protocol as proto
from app.robot.client import RobotClient, RobotTimeout
from app.robot.fakebot import FakeBot, Faults

KP = "controller.kp_nm_rad"


@pytest.fixture(params=["pty", "tcp"])
def bot(request):
    with FakeBot(transport=request.param, boot_s=0.1) as b:
        yield b


@pytest.fixture
def client(bot):
    c = RobotClient(bot.url, timeout_s=0.3)
    c.connect()
    yield c
    c.close()


def test_connect_waits_for_ready_and_reads_every_value(bot, client):
    assert client.ready is not None and client.ready.rate_hz == 200
    assert client.schema_matches
    assert len(client.values) == client.ready.n_params == len(bot.robot.table)
    assert client.values[KP].text == proto.fmt_num(bot.robot.values[KP])


def test_ack_echoes_the_value_in_force_and_the_client_shows_it(bot, client):
    r = client.set(KP, 2.123456789)
    assert r.ok and r.value == "2.12346"
    assert client.values[KP].text == r.value
    assert bot.robot.values[KP] == proto.quantize(2.123456789)
    assert client.get(KP).text == r.value


def test_nak_gives_reason_bounds_and_leaves_the_value(bot, client):
    before = client.values[KP].text
    r = client.set(KP, 99)
    assert not r.ok and r.reason == "range" and (r.lo, r.hi, r.unit) == ("0", "10", "N·m/rad")
    assert r.value == before == client.values[KP].text
    r = client.set("safety.rearm_deg", 30)  # outside its own range, 0.1..20
    assert not r.ok and r.reason == "range"
    r = client.set("safety.tilt_cutoff_deg", 1.5)  # in range, but not above rearm_deg (2)
    assert not r.ok and r.reason == "conflict" and r.lo == "2"
    r = client.set("controller.kind", "lqr")
    assert not r.ok and r.reason == "choice" and "pid_wheel" in r.unit
    r = client.set("sensors.encoder.counts_per_rev", 400.5)
    assert not r.ok and r.reason == "value"
    r = client.set("no.such", 1)
    assert not r.ok and r.reason == "unknown"


def test_lost_requests_are_retried(bot, client):
    bot.faults.drop_rx = 0.5
    bot.faults.seed = 3
    for i in range(10):
        assert client.set(KP, 1.0 + i / 10).ok
    assert client.stats.retries > 0
    assert bot.robot.values[KP] == proto.quantize(1.9)


def test_corrupted_replies_are_dropped_and_retried(bot, client):
    bot.faults.corrupt_tx = 0.4
    for i in range(10):
        r = client.set(KP, 3.0 + i / 10)
        assert r.ok and r.value == proto.fmt_num(proto.quantize(3.0 + i / 10))
    assert client.parser.stats.crc > 0


def test_duplicate_and_late_replies_are_ignored(bot, client):
    bot.faults.duplicate_tx = 1.0
    # Later than the client's timeout: the first attempt's answer and the retry's both
    # arrive (twice each); one is used, the rest are stale.
    bot.faults.delay_tx_s = 0.4
    for i in range(3):
        r = client.set(KP, 4.0 + i)
        assert r.ok and r.value == proto.fmt_num(4.0 + i)
    bot.faults.delay_tx_s = 0.0
    time.sleep(0.5)
    r = client.set(KP, 5.5)
    assert r.ok and r.value == "5.5"
    assert client.stats.stale > 0
    assert client.values[KP].text == "5.5"


def test_no_answer_times_out(bot, client):
    bot.faults.drop_rx = 1.0
    t0 = time.monotonic()
    with pytest.raises(RobotTimeout):
        client.set(KP, 1.0)
    assert time.monotonic() - t0 < 3.0


def test_gains_live_in_ram_until_save(bot, client):
    client.set(KP, 3.3)
    bot.reset(silent=True)  # a silent reset: no READY
    time.sleep(0.3)
    client.heartbeat()  # the boot id changed: the client re-reads everything
    assert client.stats.resets_seen == 1
    assert wait_for(lambda: client.values[KP].text == proto.fmt_num(bot.robot.values[KP]))
    assert client.values[KP].text != "3.3"
    client.set(KP, 3.3)
    client.save()
    bot.reset(silent=False)
    assert wait_for(lambda: client.stats.resets_seen == 2)
    assert client.get(KP).text == "3.3"


def test_passthrough_watchdog_stops_the_wheel(bot, client):
    assert client.mode("pass") == "pass"
    for _ in range(20):
        client.command(1, 0, 250)
        time.sleep(0.005)
    assert wait_for(lambda: client.raw and client.raw[-1].pwm > 0)
    last = client.raw[-1]
    assert last.pwm == round(255 * 0.85)  # the output clamp
    # The host goes quiet: within the watchdog time the wheel is stopped.
    assert wait_for(lambda: client.raw[-1].flags & 2, timeout_s=1.0)
    assert client.raw[-1].pwm == 0
    assert any(e.what == "WDT" for e in client.events)
    # The host is back, commanding every cycle again: the wheel follows.
    def back() -> bool:
        client.command(0, 1, 50)
        time.sleep(0.005)
        return client.raw[-1].pwm == 50 and client.raw[-1].in2 == 1
    assert wait_for(back)


def test_stop_is_always_accepted(bot, client):
    client.mode("pass")
    client.stop()
    assert bot.robot.mode == "stop"
    assert client.heartbeat()["mode"] == "stop"


def test_tilt_cutoff_in_tune_mode():
    with FakeBot(transport="tcp", lean_deg=20.0, boot_s=0.05) as bot, RobotClient(bot.url) as c:
        c.set("controller.kind", "off")
        assert wait_for(lambda: any(e.what == "CUTOFF" for e in c.events))
        c.telemetry_rate(50)
        assert wait_for(lambda: c.telemetry and not c.telemetry[-1].armed)
        assert c.telemetry[-1].pwm == 0


def test_garbage_on_the_line_is_counted_and_the_next_frame_answered(bot):
    port = serial.serial_for_url(bot.url, baudrate=115200, timeout=1.0)
    try:
        time.sleep(0.2)
        port.reset_input_buffer()
        port.write(b"\x00\xffjunk*1234\n" + b"x" * 300 + b"\n" + proto.encode("GET", 9, KP))
        line = port.readline()
        while line.startswith(b"READY"):
            line = port.readline()
        frame, _ = proto.decode_line(line.rstrip(b"\n"))
        assert frame is not None and frame.verb == "VAL" and frame.seq == 9
        port.write(proto.encode("STAT", 10))
        stat = proto.message(proto.decode_line(port.readline().rstrip(b"\n"))[0])
        assert stat.counters["crc"] >= 1 and stat.counters["long"] >= 1
    finally:
        port.close()


def test_bad_cli_flag_gives_a_clear_error():
    env = {**os.environ, "PYTHONPATH": os.getcwd()}
    for bad in (["--drop-rx", "2"], ["--set", "bike.nope=1"], ["--delay-tx", "abc"]):
        out = subprocess.run([sys.executable, "-m", "app.robot.fakebot", *bad], capture_output=True,
                             text=True, timeout=30, env=env)
        assert out.returncode == 2
        assert "Traceback" not in out.stderr and out.stderr.strip()


def test_cli_serves_on_a_pty():
    env = {**os.environ, "PYTHONPATH": os.getcwd()}
    proc = subprocess.Popen([sys.executable, "-m", "app.robot.fakebot", "--boot-s", "0.05"],
                            stdout=subprocess.PIPE, text=True, env=env)
    try:
        line = proc.stdout.readline()
        assert line.startswith("fakebot: serving on /dev/")
        with RobotClient(line.split()[-1]) as c:
            assert c.ready is not None and len(c.values) == c.ready.n_params
    finally:
        proc.terminate()
        proc.wait(timeout=5)


def test_faults_dataclass_defaults_are_off():
    assert Faults() == Faults(0, 0, 0, 0, 0, 0, 0)
