"""The host client against fakebot on real pseudo-terminals and sockets: write semantics,
retries, stale replies, resets, the watchdog and the tilt cutoff."""

from __future__ import annotations

import os
import random
import struct
import subprocess
import sys
import time

import pytest
import serial
from conftest import wait_for

from app.core.params import LabParams
from app.robot import protocol as proto
from app.robot.client import RobotClient, RobotTimeout
from app.robot.fakebot import FakeBot, Faults
from app.robot.fakebot.eeprom import Eeprom, Image
from app.robot.fakebot.firmware import Robot
from app.robot.table import robot_fields, schema_id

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
    before = client.stats.retries
    with pytest.raises(RobotTimeout, match=f"after {client.retries + 1} tries"):
        client.set(KP, 1.0)
    assert client.stats.retries - before == client.retries  # it gives up, not retrying forever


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
    # Held for the watchdog time again, then disarmed: the host must ask for passthrough.
    assert wait_for(lambda: any(e.what == "DISARM" for e in client.events), timeout_s=1.0)
    assert client.heartbeat()["mode"] == "stop"
    assert client.mode("pass") == "pass"

    def back() -> bool:
        client.command(0, 1, 50)
        time.sleep(0.005)
        return client.raw[-1].pwm == 50 and client.raw[-1].in2 == 1
    # (the full-duty kick may have tipped the bike past its cut-off: it is stood up again
    # after 2 s and re-arms after its hold time)
    assert wait_for(back, timeout_s=10)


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
        port.write(proto.encode("HELLO", 8, 2))
        port.write(b"\x00\xffjunk*1234\n" + b"x" * 300 + b"\n" + proto.encode("GET", 9, KP))
        line = port.readline()
        while line.startswith((b"READY", b"EVT")):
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


class Line:
    """A raw port to the robot: framed requests out, answers by sequence number."""

    def __init__(self, url: str) -> None:
        self.port = serial.serial_for_url(url, baudrate=115200, timeout=0.05)
        self.parser = proto.LineParser()
        self.seen: list[proto.Frame] = []

    def send(self, verb: str, seq: int, *args) -> None:
        self.port.write(proto.encode(verb, seq, *args))

    def ask(self, verb: str, seq: int, *args, timeout_s: float = 2.0, n: int = 1,
            progress: bool = False) -> list[proto.Frame]:
        self.send(verb, seq, *args)
        return self.wait(seq, n, timeout_s, progress)

    def wait(self, seq: int, n: int = 1, timeout_s: float = 2.0, progress: bool = False,
             ) -> list[proto.Frame]:
        out: list[proto.Frame] = []
        end = time.monotonic() + timeout_s
        while len(out) < n and time.monotonic() < end:
            for f in self.parser.feed(self.port.read(4096)):
                self.seen.append(f)
                if f.verb == "RUN" and not progress:
                    continue
                if (f.seq == seq and f.verb not in ("TEL", "RAW", "EVT", "READY")) or \
                        (f.verb == "READY" and f.seq == seq != 0):
                    out.append(f)
        return out

    def close(self) -> None:
        self.port.close()


@pytest.fixture
def line(bot):
    ln = Line(bot.url)
    time.sleep(0.2)  # booted (a TCP connection resets the robot)
    assert ln.ask("HELLO", 1, 2)[0].verb == "READY"
    yield ln
    ln.close()


def test_a_host_that_does_not_say_the_version_is_refused(bot):
    ln = Line(bot.url)
    try:
        time.sleep(0.2)
        assert ln.ask("GET", 3, KP)[0].args == ("GET", "version", "2")
        assert ln.ask("HELLO", 4)[0].args == ("HELLO", "version", "2")  # a protocol 1 host
        assert ln.ask("HELLO", 5, 1)[0].args == ("HELLO", "version", "2")
        assert ln.ask("STOP", 6)[0].args == ("STOP",)  # always accepted
        ready = proto.message(ln.ask("HELLO", 7, 2)[0])
        assert ready.protocol == 2 and ready.eeprom == "blank"
        assert ln.ask("GET", 8, KP)[0].verb == "VAL"
    finally:
        ln.close()


def test_no_line_can_stop_the_robot(bot, line):
    """3.5e38 and 1e39 overflowed a 32-bit float inside the model and killed its loop."""
    for seq, text in enumerate(("3.5e38", "1e39", "-1e39", "1e-999", "9" * 25), start=10):
        (nak,) = line.ask("SET", seq, KP, text)
        assert nak.verb == "NAK" and nak.args[:2] == (KP, "value"), nak
    rng = random.Random(1)
    verbs = sorted(proto.HOST_VERBS)
    names = [f.name for f in robot_fields()]
    for seq in range(100, 400):  # random well-framed requests, every verb
        args = [rng.choice([*names, "1e39", "-0", "x", "27", "28", "ACC", "GYRO", "x_up", "1"])
                for _ in range(rng.randrange(4))]
        line.send(rng.choice(verbs), seq, *args)
    time.sleep(0.3)
    line.port.reset_input_buffer()
    line.send("STOP", 500)
    assert line.wait(500)[0].verb == "ACK"
    assert line.ask("HELLO", 501, 2)
    assert line.ask("HB", 502)[0].verb == "ACK"
    assert bot.alive and bot.errors == 0
    c0 = bot.cycles
    time.sleep(0.2)
    assert bot.cycles > c0 + 20  # the loop runs on


def test_every_listed_bound_can_be_written(bot, client):
    """LIST announces float32 bounds (0.01 is 0.0099999998): each one is writable."""
    for name, pv in list(client.values.items()):
        before = pv.text
        for text in (pv.lo, pv.hi):
            if name == "safety.tilt_cutoff_deg":
                assert client.set("safety.rearm_deg", "0.1").ok
            if name == "safety.rearm_deg":
                assert client.set("safety.tilt_cutoff_deg", "60").ok
            r = client.set(name, text)
            assert r.ok, (name, text, r)
            assert r.value == text
        assert client.set(name, before).ok
    client.reset_values()


def test_the_boot_id_is_counted_in_eeprom(tmp_path):
    path = tmp_path / "eeprom.bin"
    boots = []
    for _ in range(3):
        with FakeBot(transport="pty", boot_s=0.05, eeprom_path=path) as bot, \
                RobotClient(bot.url) as c:
            boots.append(c.boot_id)
    assert boots[1] == boots[0] + 1 and boots[2] == boots[1] + 1
    assert struct.unpack("<H", path.read_bytes()[:2])[0] == boots[2]


def _stored(path, sens=(256.0,) * 3, bias=(0.0,) * 3, **changes):
    table = robot_fields()
    values = [float(f.choices.index(f.default)) if f.kind == "choice" else float(f.default)
              for f in table]
    for name, v in changes.items():
        values[[f.name for f in table].index(name)] = v
    Eeprom(path).store(schema_id(table), Image(tuple(values), tuple(sens), tuple(bias)))


@pytest.mark.parametrize("damage", ["range", "crc", "schema", "magic"])
def test_a_bad_eeprom_image_means_defaults_and_an_event(tmp_path, damage):
    path = tmp_path / "eeprom.bin"
    _stored(path, **{KP: 99.0 if damage == "range" else 4.5})
    data = bytearray(path.read_bytes())
    if damage == "crc":
        data[20] ^= 1
    elif damage == "schema":
        data[6:14] = b"00000000"
    elif damage == "magic":
        data[4:] = b'{"values": {}}'.ljust(len(data) - 4, b"\xff")  # the old JSON file
    path.write_bytes(bytes(data))
    with FakeBot(transport="pty", boot_s=0.3, eeprom_path=path) as bot:
        with RobotClient(bot.url) as c:
            assert c.ready.eeprom == damage
            assert c.values[KP].text == "2.96"  # the default
            assert wait_for(lambda: any(e.what == "EEPROM" and e.args == (damage,)
                                        for e in c.events))
            with pytest.raises(Exception, match="eeprom"):
                c.reload_saved()
            c.set(KP, 4.25)
            c.save()
            assert c.heartbeat()["dirty"] == "0"
        bot.reset()
        with RobotClient(bot.url) as c:
            assert c.ready.eeprom == "ok" and c.values[KP].text == "4.25"


def test_a_good_eeprom_image_is_used(tmp_path):
    path = tmp_path / "eeprom.bin"
    _stored(path, **{KP: 4.5})
    with FakeBot(transport="pty", boot_s=0.05, eeprom_path=path) as bot, RobotClient(bot.url) as c:
        assert c.ready.eeprom == "ok" and c.values[KP].text == "4.5"
        assert not any(e.what == "EEPROM" for e in c.events)


def test_a_blank_eeprom_means_the_nominal_accelerometer_calibration(tmp_path):
    """As the firmware: 256 counts/g and no bias until a six-position calibration is saved;
    a stored calibration is the one in force after a reset."""
    path = tmp_path / "eeprom.bin"
    with FakeBot(transport="pty", boot_s=0.05, eeprom_path=path) as bot, RobotClient(bot.url) as c:
        assert c.ready.eeprom == "blank"
        assert c.calibrate("SHOW")[1:7] == ("256", "256", "256", "0", "0", "0")
    _stored(path, sens=(250.0, 260.0, 255.0), bias=(1.0, -2.0, 3.0))
    with FakeBot(transport="pty", boot_s=0.05, eeprom_path=path) as bot, RobotClient(bot.url) as c:
        assert c.ready.eeprom == "ok"
        assert c.calibrate("SHOW")[1:7] == ("250", "260", "255", "1", "-2", "3")


def test_heartbeat_reports_loop_rate_overruns_and_unsaved_changes(bot, client):
    time.sleep(1.1)
    hb = client.heartbeat()
    assert 0 < int(hb["hz"]) <= 201 and int(hb["over"]) >= 0 and hb["dirty"] == "0"
    assert client.health["hz"] == int(hb["hz"])
    stat = client.counters()
    assert "over" in stat and "dup" in stat
    client.set(KP, 3.5)
    hb = client.heartbeat()
    assert hb["dirty"] == "1" and hb["hash"] == client.values_hash
    client.save()
    assert client.heartbeat()["dirty"] == "0"


def test_link_loss_warns_then_holds_then_disarms(bot, client):
    client.set("firmware.watchdog_ms", 200)
    client.set("firmware.stop_mode", "brake")
    events: list[tuple[float, proto.Event]] = []
    client.on_event = lambda e: events.append((time.monotonic(), e))
    client.mode("pass")
    t_sent = time.monotonic()  # before the last C: the robot's silence starts after this
    client.command(1, 0, 100)
    assert wait_for(lambda: any(e.what == "DISARM" for _, e in events), timeout_s=2)
    events = [(t, e) for t, e in events if e.what in ("LATE", "WDT", "DISARM")]
    assert [e.what for _, e in events] == ["LATE", "WDT", "DISARM"], events
    # Each comes no sooner than its share of the 200 ms watchdog after the last C was sent
    # (half of it, all of it, twice it); a loaded machine only makes them later.
    late, wdt, disarm = (t - t_sent for t, _ in events)
    assert 0.1 <= late < wdt and 0.2 <= wdt < disarm and disarm >= 0.4, (late, wdt, disarm)
    # LATE comes once the silence is more than half the 200 ms watchdog, and carries the gap
    # it saw in whole ms (a 100.4 ms gap reads 100), no longer than the silence seen here
    gap_ms = int(events[0][1].args[0])
    assert 100 <= gap_ms <= (events[0][0] - t_sent) * 1000, (gap_ms, events[0][0] - t_sent)
    assert client.raw[-1].pwm == 255 and client.raw[-1].in1 == client.raw[-1].in2 == 0  # brake
    hb = client.heartbeat()
    assert hb["mode"] == "stop" and int(hb["late"]) == 1
    assert client.counters()["wdt"] == 1


def test_the_watchdog_warns_holds_and_disarms_on_schedule_on_the_firmware_clock():
    now = [0.0]
    robot = Robot(LabParams(), seed=0, boot_s=0.0, clock=lambda: now[0])
    parser = proto.LineParser(ascii_only=True)

    def send(verb: str, seq: int, *args: object) -> list[bytes]:
        out: list[bytes] = []
        for frame in parser.feed(proto.encode(verb, seq, *args)):
            out += robot.receive(frame)
        return out

    send("HELLO", 1, proto.PROTOCOL_VERSION)
    for seq, (verb, *args) in enumerate([("SET", "firmware.watchdog_ms", "200"),
                                         ("SET", "firmware.stop_mode", "brake"),
                                         ("MODE", "pass"), ("C", 1, 0, 100)], 2):
        send(verb, seq, *args)
    seen: dict[str, float] = {}
    for k in range(1, 201):
        now[0] = k / 200  # the firmware's 200 Hz loop, the host silent after the C at t = 0
        for f in parser.feed(b"".join(robot.tick())):
            if f.verb == "EVT" and f.args[0] in ("LATE", "WDT", "DISARM"):
                seen.setdefault(f.args[0], now[0])
    # Each in the first period past half the watchdog, the watchdog, twice the watchdog.
    assert seen == pytest.approx({"LATE": 0.105, "WDT": 0.205, "DISARM": 0.405}, abs=1e-9)
    assert robot.mode == "stop"


def test_a_repeated_request_is_answered_the_same_without_acting_twice(bot, line):
    (first,) = line.ask("SET", 20, KP, "3")
    assert first.args == (KP, "3")
    assert line.ask("SET", 21, KP, "4")[0].args == (KP, "4")
    (again,) = line.ask("SET", 20, KP, "3")  # a retry arriving late: not applied again
    assert again == first and bot.robot.values[KP] == 4.0
    # The calibration of the six positions: a retried DONE reports the same result.
    assert line.ask("STOP", 22)[0].verb == "ACK"
    for seq, pos in enumerate(("x_up", "x_down", "y_up", "y_down", "z_up", "z_down"), 30):
        (ack,) = line.ask("CAL", seq, "ACC", pos, timeout_s=3)
        assert ack.verb == "ACK" and ack.args[:3] == ("CAL", "ACC", pos), ack
    (done,) = line.ask("CAL", 40, "ACC", "DONE")
    assert done.verb == "ACK", done
    assert line.ask("CAL", 40, "ACC", "DONE")[0] == done
    stat = proto.message(line.ask("STAT", 41)[0])
    assert stat.counters["dup"] == 2


def test_calibration_answers_progress_then_its_result(bot, client):
    client.set("estimator.gyro_calibration_s", 0.5)
    client.stop()
    seen: list[tuple[int, int]] = []
    t0 = time.monotonic()
    args = client.calibrate("GYRO", on_progress=lambda d, n: seen.append((d, n)))
    elapsed = time.monotonic() - t0
    assert args[0] == "GYRO" and len(args) == 4
    assert elapsed >= 0.4  # it averaged for about the calibration's 0.5 s (loaded: longer)
    assert seen and [n for _, n in seen] == sorted(n for _, n in seen) and seen[-1][1] == 100
    assert client.calibrate("SHOW")[7:10] == args[1:4]


def test_a_calibration_under_way_is_busy_and_its_repeat_reports_progress(bot, line):
    assert line.ask("STOP", 89)[0].verb == "ACK"
    (run,) = line.ask("CAL", 91, "ACC", "x_up", progress=True)
    assert run.verb == "RUN" and run.args == ("CAL", "0", "100")
    assert line.ask("CAL", 92, "GYRO")[0].args == ("CAL", "busy")
    assert line.ask("CAL", 91, "ACC", "x_up", progress=True)[0].verb == "RUN"
    (ack,) = line.wait(91, timeout_s=2)
    assert ack.verb == "ACK" and ack.args[:3] == ("CAL", "ACC", "x_up")
    assert line.ask("CAL", 91, "ACC", "x_up")[0] == ack  # after it: the same answer


def test_list_completes_on_a_lossy_line(bot):
    bot.faults.drop_tx = bot.faults.drop_rx = 0.2
    bot.faults.duplicate_tx = 0.1
    truth = {f.name: bot.robot._wire_value(f) for f in bot.robot.table}
    ok = 0
    c = RobotClient(bot.url, timeout_s=0.15, retries=6)
    try:
        c.connect()
        for _ in range(10):
            values = c.reload()
            ok += {n: v.text for n, v in values.items()} == truth
    finally:
        c.close()
    assert ok == 10 and c.stats.rerequested > 0


def test_get_by_index_and_param_lines_carry_index_and_type(bot, line):
    frames = line.ask("LIST", 50, n=29)
    assert [int(f.args[0]) for f in frames[:-1]] == list(range(28))
    assert {f.args[2] for f in frames[:-1]} == {"float", "int", "choice"}
    end = frames[-1]
    assert end.verb == "END" and end.args[:2] == ("LIST", "28")
    assert end.args[2] == bot.robot.values_hash()
    by_index = line.ask("GET", 51, 8)[0]
    assert by_index.verb == "VAL" and by_index.args[:3] == ("8", KP, "float")
    assert line.ask("GET", 52, 28)[0].args == ("28", "unknown")
    assert line.ask("GET", 53, "08")[0].args == ("08", "unknown")  # no leading zeros
    assert line.ask("SET", 54, 8, "3.25")[0].args == (KP, "3.25")


def test_reset_and_reload_announce_the_change(bot, client):
    client.set(KP, 3.75)
    client.save()
    client.set(KP, 1.25)
    events: list[proto.Event] = []
    client.on_event = events.append
    client.reset_values()
    assert client.values[KP].text == "2.96" and bot.robot.values[KP] == proto.quantize(2.96)
    assert wait_for(lambda: any(e.what == "CHANGED" for e in events))
    assert client.heartbeat()["dirty"] == "1"
    client.reload_saved()
    assert client.values[KP].text == "3.75" and client.heartbeat()["dirty"] == "0"


def test_values_changed_elsewhere_are_read_again(bot, client):
    bot.robot.values[KP] = 5.0  # as another host or a reset would
    client.heartbeat()  # the hash differs from the host's
    assert wait_for(lambda: client.values[KP].text == "5")
    assert client.stats.changes_seen >= 1


def test_a_preset_is_written_whole_or_not_at_all(bot, client):
    before = dict(bot.robot.values)
    # Lower both the cut-off and the re-arm below the re-arm in force: a SET at a time
    # would conflict halfway (cut-off 1.5 <= re-arm 2); one transaction does not.
    r = client.write_many({"safety.tilt_cutoff_deg": 1.5, "safety.rearm_deg": 1.0, KP: 4.0})
    assert all(x.ok for x in r.values()), r
    assert bot.robot.values["safety.tilt_cutoff_deg"] == 1.5 and bot.robot.values[KP] == 4.0
    assert client.values_hash == bot.robot.values_hash()
    # One bad value: nothing applied.
    now = dict(bot.robot.values)
    r = client.write_many({KP: 5.0, "controller.kd_nm_s_rad": 99})
    assert not r[KP].ok and r[KP].reason == "aborted"
    assert r["controller.kd_nm_s_rad"].reason == "range"
    # A conflict among the staged values: nothing applied.
    r = client.write_many({KP: 5.0, "safety.rearm_deg": 30, "safety.tilt_cutoff_deg": 25})
    assert not any(x.ok for x in r.values())
    r = client.write_many({KP: 5.0, "safety.rearm_deg": 10, "safety.tilt_cutoff_deg": 9})
    assert r["safety.rearm_deg"].reason == "conflict" and not r[KP].ok
    assert bot.robot.values == now != before


def test_a_preset_survives_a_lossy_line(bot):
    bot.faults.drop_tx = bot.faults.drop_rx = 0.2
    bot.faults.duplicate_tx = 0.1
    c = RobotClient(bot.url, timeout_s=0.15, retries=6)
    try:
        c.connect()
        table = robot_fields()
        for k in range(5):
            wanted = {f.name: (f.choices[k % len(f.choices)] if f.kind == "choice" else
                               f.lo + (f.hi - f.lo) * (0.2 + 0.1 * k)) for f in table}
            wanted.update({f.name: round(wanted[f.name]) for f in table if f.kind == "int"})
            wanted["safety.rearm_deg"] = 1.0 + k
            wanted["safety.tilt_cutoff_deg"] = 30.0 - k
            r = c.write_many(wanted)
            assert all(x.ok for x in r.values()), [x for x in r.values() if not x.ok]
            assert c.values_hash == bot.robot.values_hash()
    finally:
        c.close()


def test_a_robot_of_protocol_1_is_refused_with_a_clear_message():
    """A robot whose READY has no proto=2 (firmware 0.1.0) is not trusted with anything."""
    import socket
    import threading

    server = socket.create_server(("127.0.0.1", 0))
    port = server.getsockname()[1]
    banner = proto.encode("READY", 0, "fw=0.1.0", "schema=494d75ac", "boot=3", "rate=200", "n=28")

    def old_robot():
        conn, _ = server.accept()
        with conn:
            conn.sendall(banner)
            data = b""
            while b"\n" not in data:
                chunk = conn.recv(256)
                if not chunk:
                    return
                data += chunk
            seq = proto.decode_line(data.split(b"\n")[0])[0].seq
            conn.sendall(proto.encode("READY", seq, "fw=0.1.0", "schema=494d75ac", "boot=3",
                                      "rate=200", "n=28"))
            time.sleep(0.5)

    t = threading.Thread(target=old_robot, daemon=True)
    t.start()
    c = RobotClient(f"socket://127.0.0.1:{port}", ready_timeout_s=2.0)
    try:
        with pytest.raises(Exception, match=r"speaks protocol 1 and this host speaks 2"):
            c.connect()
        assert c.values == {}
    finally:
        c.close()
        server.close()
