"""Sweeps on the batch simulator: held against ``bikelab simulate``'s scalar path, the
poles and the minimum gain, and ``bikelab sweep``'s output and bad input."""

from __future__ import annotations

import csv
import math
import subprocess
import sys

import numpy as np
import pytest

from app.core.metrics import METRICS, SIMULATE_METRICS, SWEEP_UNITS
from app.core.params import LabParams, with_assignments
from app.core.simbike import SimBike, Summary, run
from app.core.sweep import (
    Axis,
    SweepError,
    batch_plant,
    boot_calibrations,
    grid_params,
    max_push,
    run_batch,
    sweep,
)
from control.calibration import Calibration

PUSH = [(1.0, 0.03)]


def scalar(p: LabParams, seed: int = 0, duration_s: float = 5.0, pushes=PUSH):
    s = run(SimBike.from_params(p, seed, 3.0), duration_s, pushes)
    return (not s.fell), (s.fall_time_s if s.fell else math.nan)


def test_batch_verdict_and_fall_times_agree_with_simulate_on_a_gain_grid():
    """5 × 5 (Kp, Kd), 3° start, a push at 1 s, the schema's sensors (noise, bias, scale
    errors, counts) on both sides with one seed: stands/falls as ``bikelab simulate``
    says on every cell, and every fall within 2% of its time (they are the same runs)."""
    x = Axis.parse("controller.kp_nm_rad=0:6:5")
    y = Axis.parse("controller.kd_nm_s_rad=0:0.6:5")
    ps = grid_params(LabParams(), x, y)
    batch = run_batch(ps, 5.0, 3.0, PUSH, sensors="noisy", seed=0)
    runs = [scalar(p, 0) for p in ps]
    stands = np.array([r[0] for r in runs])
    assert np.array_equal(stands, batch["survived"] > 0)
    assert 0 < stands.sum() < len(ps) - 5  # the grid has both verdicts, and falls to time
    t0 = np.array([r[1] for r in runs])
    falls = ~stands
    rel = np.abs(batch["fall_time_s"][falls] - t0[falls]) / t0[falls]
    assert rel.max() <= 0.02, rel
    assert np.mean(rel < 1e-9) >= 0.8, rel  # most in the very same control period


def test_noisy_batch_bike_is_the_scalar_run_on_the_same_seed():
    """One bike, the default controller and sensors, seed 7, a push: the batch run reads
    the same counts as ``SimBike`` (its boot, calibration and noise draws included), so its
    metrics are the scalar run's. (Round-off apart: between the steps of a count or a PWM
    value the loop does not see it, so it grows at the open-loop pendulum's ~9.6/s and
    reaches 1e-7° in about 2 s.)"""
    p = LabParams()
    pushes = [(0.5, 0.06)]
    s = run(SimBike.from_params(p, 7, 2.0), 2.0, pushes)
    m = run_batch([p], 2.0, 2.0, pushes, sensors="noisy", seed=7)
    assert not s.fell and m["survived"][0] == 1.0
    assert m["max_abs_lean_deg"][0] == pytest.approx(s.max_abs_lean_deg, rel=1e-9)
    assert m["final_lean_deg"][0] == pytest.approx(s.final_lean_deg, abs=1e-5)
    assert m["rms_lean_deg"][0] == pytest.approx(s.rms_lean_deg, rel=1e-7)
    assert m["peak_abs_wheel_speed_rad_s"][0] == pytest.approx(s.peak_abs_wheel_speed_rad_s, rel=1e-7)
    assert m["settle_time_s"][0] == pytest.approx(s.settle_time_s, abs=1e-9)
    # Another seed is another run.
    other = run_batch([p], 2.0, 2.0, pushes, sensors="noisy", seed=8)
    assert other["rms_lean_deg"][0] != pytest.approx(s.rms_lean_deg, rel=1e-4)


def test_noisy_bikes_with_their_own_sensors_are_their_own_scalar_runs():
    """Bikes of one batch with other sensor errors, IMU offset and ballast: each reads
    what its own ``SimBike`` reads (its own calibration, the seed's noise)."""
    ps = [LabParams(),
          with_assignments(LabParams(), ["sensors.gyro.bias.x=-3", "sensors.accel.noise_ug_rthz=600",
                                         "sensors.accel.scale_error.y=3"]),
          with_assignments(LabParams(), ["bike.imu_offset_deg=2", "bike.ballast_mass_kg=0.3"])]
    m = run_batch(ps, 1.5, 3.0, [], sensors="noisy", seed=2)
    for i, p in enumerate(ps):
        s = run(SimBike.from_params(p, 2, 3.0), 1.5)
        assert m["max_abs_lean_deg"][i] == pytest.approx(s.max_abs_lean_deg, rel=1e-9), i
        assert m["rms_lean_deg"][i] == pytest.approx(s.rms_lean_deg, rel=1e-7), i
        assert m["final_lean_deg"][i] == pytest.approx(s.final_lean_deg, rel=1e-6, abs=1e-7), i


@pytest.mark.parametrize("assignments", [
    [], ["estimator.accel_calibration=nominal"], ["estimator.gyro_calibration_s=10"],
    ["estimator.gyro_calibration_s=0"]])
def test_batch_boot_is_simbikes(assignments):
    """The batch's boot draws as ``SimBike``'s: the same calibration, then the same counts
    (the registers after the boot, and after a period of physics)."""
    p = with_assignments(LabParams(), assignments)
    for seed in (0, 5):
        bike = SimBike.from_params(p, seed, 3.0)
        plant = batch_plant([p], 3.0, "noisy", seed)
        cal, want = boot_calibrations(plant, [p])[0], bike.calibration
        assert cal.accel_sensitivity == want.accel_sensitivity and cal.accel_bias == want.accel_bias
        assert cal.gyro_bias[0] == want.gyro_bias[0]  # the batch's gyro is its x axis alone
        for _ in range(2):
            s, b = bike.plant.read(), plant.read()
            assert [int(v[0]) for v in b.accel] == list(s.accel)
            assert int(b.gyro_x[0]) == s.gyro[0] and int(b.encoder_count[0]) == s.encoder_count
            bike.plant.advance(p.steps_per_control)
            plant.advance(p.steps_per_control)


def test_ideal_sensors_boot_to_the_nominal_calibration():
    p = LabParams()
    plant = batch_plant([p, p], 3.0, "ideal")
    assert boot_calibrations(plant, [p, p]) == [Calibration(), Calibration()]


def test_metrics_are_nan_where_undefined_and_finite_elsewhere():
    ps = [with_assignments(LabParams(), [f"controller.kind={k}"]) for k in ("pid_wheel", "off")]
    m = run_batch(ps, 2.0, 3.0)
    assert m["survived"].tolist() == [1.0, 0.0]
    assert math.isnan(m["fall_time_s"][0]) and 0.2 < m["fall_time_s"][1] < 0.5
    assert math.isfinite(m["settle_time_s"][0]) and math.isnan(m["settle_time_s"][1])
    assert m["final_lean_deg"][1] == pytest.approx(LabParams().bike.fall_lean_deg)
    for name in ("max_abs_lean_deg", "peak_abs_wheel_speed_rad_s", "peak_wheel_fraction", "rms_lean_deg"):
        assert np.all(np.isfinite(m[name]))
    assert 0 < m["peak_wheel_fraction"][0] < 1


def test_simulate_and_sweep_report_one_set_of_metric_names():
    """Summary's fields and a batch run's keys are the names of app/core/metrics.py."""
    summary = run(SimBike.from_params(LabParams(), 0, 3.0), 0.2).as_dict()
    assert set(summary) == set(SIMULATE_METRICS)
    assert {f for f in Summary.__dataclass_fields__ if not f.startswith("_")} == set(SIMULATE_METRICS)
    batch = run_batch([LabParams()], 0.2)
    assert list(batch.values) == [m for m in SWEEP_UNITS if m != "max_push_ns"]
    shared = {m.name for m in METRICS if m.simulate and m.sweep}
    assert {"max_abs_lean_deg", "peak_abs_wheel_speed_rad_s", "rms_lean_deg"} <= shared


def test_largest_push_bisection_brackets_the_scalar_runs():
    p = LabParams()
    j = float(max_push([p], 1.0, 3.0, 0.0, iterations=8)[0])
    assert 0.01 < j < 0.5
    assert scalar(p, 0, 3.0, [(1.0, 0.93 * j)])[0]
    assert not scalar(p, 0, 3.0, [(1.0, 1.07 * j)])[0]
    off = with_assignments(p, ["controller.kind=off"])
    assert math.isnan(max_push([off], 1.0, 3.0, 1.0, iterations=2)[0])


def test_sweep_shapes_and_one_dimensional_sweeps():
    p = LabParams()
    r = sweep(p, Axis.parse("controller.kp_nm_rad=0:4:6"), Axis.parse("bike.ballast_mass_kg=0:0.5:3"),
              duration_s=1.0, metrics=["survived"])
    assert r.metrics["survived"].shape == (3, 6)
    one = sweep(p, Axis.parse("controller.kp_nm_rad=0:4:7"), duration_s=1.0)
    assert one.metrics["survived"].shape == (7,)
    assert one.metrics["survived"][0] == 0 and one.metrics["survived"][-1] == 1


@pytest.mark.parametrize("text, message", [
    ("controller.kp_nm_rad", "expected NAME=LO:HI:N"),
    ("controller.nope=0:1:5", "unknown parameter"),
    ("controller.kind=0:1:5", "cannot be swept"),
    ("controller.kp_nm_rad=0:6", "is not LO:HI:N"),
    ("controller.kp_nm_rad=a:6:5", "with numbers"),
    ("controller.kp_nm_rad=0:6:1", "N must be from 2"),
    ("controller.kp_nm_rad=3:1:5", "HI must be above LO"),
    ("controller.kp_nm_rad=0:60:5", "outside the allowed"),
    ("controller.kp_nm_rad=nan:6:5", "finite"),
])
def test_bad_axes_are_refused_in_one_line(text, message):
    with pytest.raises(SweepError, match=message):
        Axis.parse(text)


def bikelab(*args: str, cwd=None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "app.cli", *args], capture_output=True,
                          text=True, timeout=120, cwd=cwd)


def test_cli_writes_csv_and_png(tmp_path):
    out_csv, out_png = tmp_path / "map.csv", tmp_path / "map.png"
    r = bikelab("sweep", "--x", "controller.kp_nm_rad=0:6:8", "--y", "controller.kd_nm_s_rad=0:0.6:6",
                "--push", "1:0.03", "--duration", "2", "--csv", str(out_csv), "--png", str(out_png))
    assert r.returncode == 0, r.stderr
    assert '"cells": 48' in r.stdout
    rows = list(csv.reader(out_csv.open()))
    assert rows[0][:3] == ["controller.kp_nm_rad", "controller.kd_nm_s_rad", "survived"]
    assert len(rows) == 49
    assert {row[2] for row in rows[1:]} == {"0", "1"}
    assert out_png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize("args, message", [
    (["--x", "controller.kp_nm_rad=0:6"], "LO:HI:N"),
    (["--x", "controller.zzz=0:6:5"], "unknown parameter"),
    (["--x", "controller.kp_nm_rad=0:99:5"], "outside the allowed"),
    (["--x", "controller.kp_nm_rad=0:6:5", "--y", "controller.kp_nm_rad=0:6:5"], "both sweep"),
    (["--x", "controller.kp_nm_rad=0:6:5", "--metric", "speed"], "invalid choice"),
    (["--x", "controller.kp_nm_rad=0:6:5", "--set", "bike.frame_mass_kg=-1"], "frame_mass_kg"),
    (["--x", "controller.kp_nm_rad=0:6:5", "--push", "9:0.1", "--duration", "2"], "after the end"),
    (["--x", "controller.kp_nm_rad=0:6:5", "--csv", "/nonexistent/dir/x.csv"], "cannot write"),
    (["--x", "controller.kp_nm_rad=0:6:5", "--duration", "nan"], "finite"),
    (["--x", "physics.rate_hz=1000:1500:3"], "whole multiple"),
])
def test_cli_bad_input_is_one_line_and_exit_2(args, message):
    r = bikelab("sweep", *args)
    assert r.returncode == 2, (r.stdout, r.stderr)
    assert message in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
    assert r.stdout == ""


def test_map_service_computes_one_at_a_time_newest_request_per_owner():
    """Three owners queue maps: one runs, the rest wait in order with their places; an
    owner's newer request replaces its waiting one; results and refusals come back."""
    import threading

    from app.core.sweep import MapPicture
    from app.runtime.maps import MapRequest, MapService, PolesRequest, PolesResult

    service = MapService()
    try:
        done: dict[str, object] = {}
        progress: list[float] = []
        lock = threading.Condition()

        def finish(owner):
            def on_done(result):
                with lock:
                    done[owner] = result
                    lock.notify_all()
            return on_done

        base = LabParams()
        x = Axis.parse("controller.kp_nm_rad=0:6:12")
        y = Axis.parse("controller.kd_nm_s_rad=0:0.6:12")
        big = MapRequest(base, x, y, "survived", duration_s=3.0)
        small = MapRequest(base, Axis.parse("controller.kp_nm_rad=0:6:3"),
                           Axis.parse("controller.kd_nm_s_rad=0:0.6:3"), "survived", duration_s=0.5)
        assert service.submit("a", big, finish("a"), progress.append) == 0
        assert service.submit("b", small, finish("b")) == 1
        assert service.submit("c", small, finish("c")) == 2
        assert service.position("b") == 1 and service.position("c") == 2
        # b asks again: its waiting request is replaced and it goes to the back.
        bad = MapRequest(base, x, y, "no_such_metric", duration_s=0.5)
        assert service.submit("b", bad, finish("b")) == 2
        assert service.position("c") == 1
        with lock:
            assert lock.wait_for(lambda: len(done) == 3, timeout=240)
        assert isinstance(done["a"], MapPicture) and done["a"].rgb.shape == (420, 560, 3)
        assert done["a"].result.metrics["survived"].shape == (12, 12)
        assert isinstance(done["c"], MapPicture)
        assert isinstance(done["b"], Exception) and "no_such_metric" in str(done["b"])
        assert service.position("a") is None
        service.submit("a", PolesRequest(base), finish("poles"))
        with lock:
            assert lock.wait_for(lambda: "poles" in done, timeout=120)
        r = done["poles"]
        assert isinstance(r, PolesResult) and 0.68 <= r.min_kp_nm_rad <= 0.71 and r.max_abs_pole < 1
    finally:
        service.close()
