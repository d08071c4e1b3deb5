"""Processor in the loop: the firmware's own binary (firmware/build.sh --pil) on libsimavr's
ATmega32U4, against the simulated body, in lock-step (firmware/pil).

What a maker would find out by flashing it: it boots and says READY, balances, recovers a
push about as well as the Python brain, closes its 200 Hz loop within the cycle budget,
stops the wheel on link loss and on a tilt, re-arms, and keeps SAVEd values over a reset.
"""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import time

import pytest
from conftest import ROOT, load_pil

from app.core.params import LabParams
from app.core.simbike import SimBike, run
from app.robot import protocol as proto

pil = load_pil()
PUSH_AT_S, RUN_S, UPRIGHT_DEG = 1.0, 4.0, 5.0  # as benchmarks/push_recovery.py


def answer(frames: list[proto.Frame]) -> proto.Frame:
    return frames[-1]


def value_of(frame: proto.Frame, name: str) -> str:
    """The value in a VAL/PAR line, with or without the index and type before it."""
    a = list(frame.args)
    i = a.index(name)
    return a[i + 2] if a[i + 1] in ("float", "int", "choice") else a[i + 1]


def test_boots_to_ready_with_the_gy80_configured():
    bike = pil.PilBike(seed=3, telemetry_hz=0)
    try:
        ready = [f for f in bike.replies if f.verb == "READY"]
        assert ready, bike.replies
        kv = dict(a.split("=", 1) for a in ready[-1].args)
        assert kv["rate"] == "200" and kv["n"] == "28"
        # The gyro bias is measured for estimator.gyro_calibration_s (2 s) before READY.
        assert bike.boot_s == pytest.approx(2.0, abs=0.05)
        b = bike.board
        assert b.chip_register(pil._board.ACCEL, 0x2D) == 0x08  # POWER_CTL: measure
        assert b.chip_register(pil._board.ACCEL, 0x31) == 0x08  # full resolution, ±2 g
        assert b.chip_register(pil._board.ACCEL, 0x2C) == 0x0B  # 200 Hz
        assert b.chip_register(pil._board.GYRO, 0x20) == 0x9F  # 400 Hz, on
        assert b.chip_register(pil._board.MAG, 0x02) == 0x00  # continuous
        assert b.chip_register(pil._board.GYRO, 0x0F) == 0xD3  # WHO_AM_I untouched
        assert b.unknown_addresses == 0  # no transaction to a chip the board lacks
    finally:
        bike.close()


@pytest.mark.timeout(1800)
def test_balances_the_default_bike_30_s_from_2_degrees():
    bike = pil.PilBike(seed=0, lean_deg=2.0)
    try:
        summary = run(bike, 30.0)
    finally:
        bike.close()
    assert not summary.fell
    assert summary.max_abs_lean_deg < 2.5
    assert abs(summary.final_lean_deg) < 1.0
    assert summary.settle_time_s is not None and summary.settle_time_s < 2.0
    assert bike.events == []  # no cutoff


def test_recovers_a_005_ns_push_and_tracks_the_body():
    bike = pil.PilBike(seed=1, lean_deg=0.0)
    rows = []
    try:
        summary = run(bike, 4.0, pushes=[(1.0, 0.05)], on_record=rows.append)
    finally:
        bike.close()
    assert not summary.fell and abs(summary.final_lean_deg) < 1.0
    assert summary.max_abs_lean_deg > 1.0  # the push was felt
    # The firmware's own estimate (its TEL lines) follows the true lean.
    late = [r for r in rows if r.t_s > 0.5]
    errs = [abs(r.lean_est_deg - r.lean_deg) for r in late]
    assert max(errs) < 3.0  # during the shove the accelerometer feels the push too
    assert sum(errs) / len(errs) < 0.3


def _survives(make, impulse: float) -> bool:
    bike = make()
    try:
        s = run(bike, RUN_S, pushes=[(PUSH_AT_S, impulse)])
    finally:
        if hasattr(bike, "close"):
            bike.close()
    return not s.fell and abs(s.final_lean_deg) < UPRIGHT_DEG


def _largest(make, lo: float, hi: float, iters: int) -> float:
    assert _survives(make, lo), f"does not survive {lo} N·s"
    if _survives(make, hi):
        return hi
    for _ in range(iters):
        mid = 0.5 * (lo + hi)
        if _survives(make, mid):
            lo = mid
        else:
            hi = mid
    return lo


@pytest.mark.timeout(1800)
def test_largest_recoverable_push_is_within_10_percent_of_the_python_brains():
    params = LabParams()
    j_lim = params.derived()["pivot_inertia_kgm2"] * params.derived()["recovery_limit_rad_s"] \
        / params.bike.wheel_axle_height_m
    python = _largest(lambda: SimBike.from_params(params, seed=2), 0.3 * j_lim, 1.1 * j_lim, 8)
    flashed = _largest(lambda: pil.PilBike(params, seed=2, telemetry_hz=0),
                       0.8 * python, 1.2 * python, 4)
    assert flashed == pytest.approx(python, rel=0.10), (flashed, python, j_lim)


@pytest.mark.timeout(1800)
def test_cycle_budget_per_control_period():
    """Cycles from the sensor read to the loop's next poll, plus the host lines handled, per
    5 ms period (80,000 cycles at 16 MHz), with telemetry at 50 Hz and heartbeats at 10 Hz
    as the dashboard's robot link runs them (every 21 periods here, so that a heartbeat
    falls on every phase of the TEL lines). BENCHMARKS.md has the figures. The target:
    the worst period under 50%. A TEL line is made over two periods, half in each, and
    its work never shares a period with a host line's answer; none may overrun."""
    bike = pil.PilBike(seed=4, lean_deg=1.0, telemetry_hz=50)
    try:
        for k in range(400):  # 2 s
            if k % 21 == 0:
                bike.send("HB")
            bike.step()
        budget = bike.budget.summary()
        b = bike.budget
        bike.request("LIST")  # the longest answer
        stack_free = bike.board.stack_free
    finally:
        bike.close()
    # The stack's high-water mark (painted SRAM the stack overwrote) leaves room.
    assert stack_free > 64, stack_free
    assert budget["periods"] >= 395
    # Reading three chips over TWI and running the brain is real work: a measurement
    # that counted nothing would pass the limits below.
    assert budget["control_median_cycles"] > 5000
    assert budget["protocol_max_cycles"] > 0
    quiet = [c for c, p, k in zip(b.control, b.protocol, b.link, strict=True) if k == 0 and p == 0]
    assert len(quiet) > 200
    assert max(quiet) < 0.5 * pil.PERIOD_CYCLES  # sensors, estimator, controller, driver
    # A period that answered a heartbeat did no TEL work (that waited a period): its own
    # work is a quiet period's.
    answered = [c for c, p in zip(b.control, b.protocol, strict=True) if p > 0]
    assert len(answered) >= 15
    assert max(answered) < max(quiet) + 2000, (max(answered), max(quiet))
    assert budget["max_cycles"] < 0.5 * pil.PERIOD_CYCLES, budget
    assert budget["median_cycles"] < 0.5 * pil.PERIOD_CYCLES
    # No period overruns, even with the real bus's time: the emulated TWI moves a byte in
    # 9 µs, a 400 kHz bus in 22.5 µs (27 bytes a period: +5,800 cycles on the robot).
    assert budget["max_cycles"] + 5800 < pil.PERIOD_CYCLES, budget


def test_watchdog_stops_the_wheel_within_its_timeout():
    bike = pil.PilBike(seed=5, telemetry_hz=0)
    try:
        assert answer(bike.request("MODE", "pass", held=True)).verb == "ACK"
        for k in range(10):
            if k:
                bike.hold(20)
            bike.send("C", 1, 0, 120)
        while bike.board.rx_pending:
            bike.hold(1)
        last_c = bike.held_s  # the last command has reached the USART
        pins = bike.hold(2)
        assert (pins[-1].in1, pins[-1].in2, pins[-1].pwm) == (1, 0, 120)
        stopped_at = None
        for _ in range(400):
            p = bike.hold(1)[-1]
            if p.pwm == 0:
                stopped_at = bike.held_s
                break
        assert stopped_at is not None, "the wheel kept running"
        timeout_s = LabParams().firmware.watchdog_ms / 1000.0
        period = 1 / 200
        assert timeout_s - period <= stopped_at - last_c <= timeout_s + period + 0.002
        assert any(e.endswith("WDT") for _, e in bike.events)
    finally:
        bike.close()


@pytest.mark.timeout(1800)
def test_tilt_cutoff_stops_the_motor_and_rearms_upright():
    bike = pil.PilBike(seed=6, telemetry_hz=0)
    try:
        bike.plant.push(0.3)  # far past what the wheel can recover
        cut_at = None
        for _ in range(400):
            bike.step()
            if any(e == "CUTOFF" for _, e in bike.events):
                cut_at = bike.plant.t_s
                break
        assert cut_at is not None, "no cutoff"
        cutoff = LabParams().safety.tilt_cutoff_deg
        assert cutoff - 1.0 < abs(bike.plant.lean_deg) < cutoff + 6.0  # the estimate lags
        for _ in range(40):  # lying on the ground: the motor stays off
            bike.step()
            assert bike.plant.state().pwm == 0
        # Stood up by hand and held still: re-arms once upright for rearm_hold_s.
        bike.plant.reset(0.0)
        bike.lean0_deg = 0.0
        t0 = bike.held_s
        for _ in range(3000):
            bike.hold(1)
            if any(e == "REARM" for _, e in bike.events):
                break
        assert any(e == "REARM" for _, e in bike.events)
        waited = bike.held_s - t0
        assert LabParams().safety.rearm_hold_s <= waited < 2.5
        bike.release()
        summary = run(bike, 2.0)
        assert not summary.fell
        assert max(abs(r) for r in [summary.max_abs_lean_deg]) < 3.0
    finally:
        bike.close()


def test_save_persists_over_an_emulated_reset():
    bike = pil.PilBike(seed=7, telemetry_hz=0)
    try:
        boot0 = dict(a.split("=", 1) for a in bike.replies[0].args)["boot"]
        assert answer(bike.request("SET", "controller.kp_nm_rad", "3.5", held=True)).verb == "ACK"
        assert answer(bike.request("SAVE", held=True)).verb == "ACK"
        assert answer(bike.request("SET", "controller.kd_nm_s_rad", "0.2", held=True)).verb == "ACK"
        bike.power_cycle()
        ready = [f for f in bike.replies if f.verb == "READY"][-1]
        boot1 = dict(a.split("=", 1) for a in ready.args)["boot"]
        assert int(boot1) == int(boot0) + 1
        kp = answer(bike.request("GET", "controller.kp_nm_rad", held=True))
        kd = answer(bike.request("GET", "controller.kd_nm_s_rad", held=True))
        assert value_of(kp, "controller.kp_nm_rad") == "3.5"  # saved
        kd_default = proto.fmt_num(LabParams().controller.kd_nm_s_rad)
        assert value_of(kd, "controller.kd_nm_s_rad") == kd_default  # not saved
    finally:
        bike.close()


@pytest.mark.timeout(1800)
def test_a_seed_reproduces_a_run_exactly():
    def rows(seed):
        bike = pil.PilBike(seed=seed, lean_deg=1.5)
        out = []
        try:
            run(bike, 1.0, pushes=[(0.5, 0.02)], on_record=out.append)
        finally:
            bike.close()
        return [repr(r.values()) for r in out]  # as text: an unknown (NaN) equals itself

    a, b, c = rows(11), rows(11), rows(12)
    assert a == b
    assert a != c


def test_bikelab_pil_headless_prints_the_summary_and_csv(tmp_path):
    csv_path = tmp_path / "run.csv"
    out = subprocess.run([sys.executable, "-m", "app.cli", "pil", "--duration", "1", "--lean0-deg",
                          "2", "--csv", str(csv_path)], capture_output=True, text=True, cwd=ROOT,
                         timeout=300)
    assert out.returncode == 0, out.stderr
    summary = json.loads(out.stdout)
    sim = subprocess.run([sys.executable, "-m", "app.cli", "simulate", "--duration", "1"],
                         capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert set(json.loads(sim.stdout)) == set(summary) - {"pil"}
    assert not summary["fell"]
    assert summary["pil"]["speed_sim_s_per_wall_s"] > 0
    assert summary["pil"]["cycle_budget"]["periods"] >= 195
    lines = csv_path.read_text().splitlines()
    assert lines[0].split(",")[:3] == ["t_s", "lean_deg", "lean_est_deg"]
    assert len(lines) == 201
    bad = subprocess.run([sys.executable, "-m", "app.cli", "pil", "--set", "controller.kind=lqr"],
                         capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert bad.returncode == 2 and bad.stderr.count("\n") == 1
    assert "no controller.kind 'lqr'" in bad.stderr


def _lines(sock: socket.socket, want_seq: int, timeout_s: float = 20.0) -> proto.Frame:
    parser = proto.LineParser()
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        sock.settimeout(max(0.05, deadline - time.monotonic()))
        try:
            data = sock.recv(4096)
        except TimeoutError:
            continue
        for f in parser.feed(data):
            if f.seq == want_seq and f.verb in ("ACK", "NAK", "VAL", "READY"):
                return f
    raise AssertionError(f"no answer to seq {want_seq}")


def _serve(eeprom):
    proc = subprocess.Popen([sys.executable, "-m", "app.cli", "pil", "--tcp", "0", "--eeprom",
                             str(eeprom), "--lean0-deg", "0"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, cwd=ROOT)
    line = proc.stdout.readline()
    assert "socket://" in line, line + proc.stderr.read()
    host, port = line.strip().rsplit("socket://", 1)[1].split(":")
    return proc, socket.create_connection((host, int(port)), timeout=10)


@pytest.mark.timeout(1800)
def test_served_on_tcp_with_its_eeprom_in_a_file(tmp_path):
    """The emulated robot on a socket, as a host (bikelab serve's robot link) sees it; a
    SAVEd value is in the EEPROM file and there after the process restarts."""
    eeprom = tmp_path / "robot.eeprom"
    proc, sock = _serve(eeprom)
    try:
        sock.sendall(proto.encode("HELLO", 9, proto.PROTOCOL_VERSION))  # as the host does first
        assert _lines(sock, 9).verb == "READY"
        sock.sendall(proto.encode("SET", 1, "controller.kp_nm_rad", "4.25"))
        assert _lines(sock, 1).verb == "ACK"
        before = eeprom.read_bytes()  # written at start: what the robot's EEPROM held
        sock.sendall(proto.encode("SAVE", 2))
        assert _lines(sock, 2).verb == "ACK"
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and eeprom.read_bytes() == before:
            time.sleep(0.05)
        assert eeprom.read_bytes() != before, "SAVE did not reach the file"
    finally:
        sock.close()
        proc.terminate()
        proc.wait(10)
    assert eeprom.stat().st_size == 1024
    proc, sock = _serve(eeprom)
    try:
        sock.sendall(proto.encode("HELLO", 9, proto.PROTOCOL_VERSION))
        assert _lines(sock, 9).verb == "READY"
        sock.sendall(proto.encode("GET", 3, "controller.kp_nm_rad"))
        val = _lines(sock, 3)
        assert val.verb == "VAL" and value_of(val, "controller.kp_nm_rad") == "4.25"
    finally:
        sock.close()
        proc.terminate()
        proc.wait(10)
