"""The lessons' experiments on the whole bike: a student's parameters on a fresh
``SimBike``, run headless (app/core/simbike.py), and the numbers read off.

Nothing here integrates or controls: the body is sim/'s, the brain control/'s (the seed
law is ``control.controllers.Seed``, the estimators the brain's own), and the bike is
composed by app/core/simbike.py.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from app.core import experiments
from app.core.lessons.result import RunResult, thin, with_patch
from app.core.params import LabParams, apply_patch
from app.core.row import Row
from app.core.simbike import SimBike, Summary, brain_config, lqr_design, run
from control.brain import Brain
from control.controllers import Estimate, Seed
from sim.imu import Gy80, ImuSample
from sim.motor import MotorModel
from sim.reference import fall_time_s

DEG = math.pi / 180.0


# ---- 1: the inverted pendulum falls ----------------------------------------------------
def drop(params: LabParams, lean0_deg: float = 5.0, lean1_deg: float = 30.0,
         other: dict[str, Any] | None = None) -> RunResult:
    """Controller off, released at rest at ``lean0_deg``: the time to reach ``lean1_deg``
    (and, with ``other``, the same for the bike with that patch, for comparison)."""
    p = with_patch(params, {"controller": {"kind": "off"}})
    bike = SimBike.from_params(p, seed=1, lean_deg=lean0_deg)
    t, lean = [0.0], [lean0_deg]
    crossed = None
    while bike.plant.t_s < 3.0:
        bike.step()
        r = bike.plant.state()
        t.append(r.t_s)
        lean.append(math.degrees(r.lean_rad))
        if lean[-1] >= lean1_deg and crossed is None:
            # Interpolate between the two control periods around the crossing.
            f = (lean1_deg - lean[-2]) / (lean[-1] - lean[-2])
            crossed = t[-2] + f * (t[-1] - t[-2])
        if r.fallen or (crossed is not None and r.t_s > crossed + 0.05):
            break
    d = p.derived()
    lam = d["unstable_pole_rad_s"]
    ts, ys = thin(t, lean)
    compared = {"other_fall_time_s": math.nan, "other_static_max_lean_deg": math.nan}
    if other:
        q = apply_patch(params, other)
        compared = {"other_fall_time_s": drop(q, lean0_deg, lean1_deg).values["fall_time_s"],
                    "other_static_max_lean_deg": q.derived()["static_max_lean_deg"]}
    return RunResult(
        {**compared, "fall_time_s": crossed if crossed is not None else math.nan,
         "lambda_rad_s": lam,
         "linear_prediction_s": math.acosh(lean1_deg / lean0_deg) / lam,
         "energy_prediction_s": fall_time_s(p.bike, lean0_deg * DEG, lean1_deg * DEG),
         "lean0_deg": lean0_deg, "lean1_deg": lean1_deg},
        {"t_s": ts, "lean_deg": ys})


# ---- runs of the whole bike ------------------------------------------------------------
def _stand(params: LabParams, seconds: float, lean0_deg: float = 0.0,
           pushes: tuple[tuple[float, float], ...] = (), seed: int = 3
           ) -> tuple[Summary, dict[str, list[float]]]:
    bike = SimBike.from_params(params, seed=seed, lean_deg=lean0_deg)
    t: list[float] = []
    lean: list[float] = []
    wheel: list[float] = []

    def on(r: Row) -> None:
        t.append(r.t_s)
        lean.append(r.lean_deg)
        wheel.append(r.wheel_speed_rad_s)

    s = run(bike, seconds, pushes, on_record=on)
    return s, {"t_s": t, "lean_deg": lean, "wheel_rad_s": wheel}


def stand(params: LabParams, seconds: float = 10.0, lean0_deg: float = 2.0,
          patch: dict[str, Any] | None = None) -> RunResult:
    """The student's bike released at ``lean0_deg``: does it stand ``seconds``?"""
    p = with_patch(params, patch)
    s, rec = _stand(p, seconds, lean0_deg)
    no_load = p.motor.no_load_speed_rad_s
    lean = np.abs(np.array(rec["lean_deg"]))
    late = lean[len(lean) // 2:] if len(lean) else lean
    ts, ys = thin(rec["t_s"], rec["lean_deg"])
    _, ws = thin(rec["t_s"], rec["wheel_rad_s"])
    return RunResult({
        "stood": not s.fell, "stood_s": s.fall_time_s if s.fell else seconds,
        "max_abs_lean_deg": s.max_abs_lean_deg,
        "min_abs_lean_late_deg": float(late.min()) if len(late) else math.nan,
        "peak_wheel_fraction": s.peak_abs_wheel_speed_rad_s / no_load,
        "kp_nm_rad": p.controller.kp_nm_rad, "kd_nm_s_rad": p.controller.kd_nm_s_rad,
        "kw_nm_s_rad": p.controller.kw_nm_s_rad, "controller": p.controller.kind,
        "seed_gain": p.controller.seed_gain_pwm_deg2,
        "min_kp_nm_rad": p.derived()["min_kp_nm_rad"]},
        {"t_s": ts, "lean_deg": ys, "wheel_rad_s": ws})


def stand_two(params: LabParams, seconds: float = 30.0, lean0_deg: float = 0.0,
              other: dict[str, Any] | None = None) -> RunResult:
    """The student's bike and the same bike with ``other`` applied, side by side."""
    a = stand(params, seconds, lean0_deg)
    b = stand(params, seconds, lean0_deg, patch=other)
    v = {f"{k}": val for k, val in a.values.items()}
    v.update({f"other_{k}": val for k, val in b.values.items()})
    return RunResult(v, {"t_s": a.series["t_s"], "lean_deg": a.series["lean_deg"],
                         "other_lean_deg": b.series["lean_deg"]})


def seed_torque(params: LabParams, lean_deg: float = 1.0) -> RunResult:
    """The document's law at ``lean_deg``, wheel at rest: motor torque against gravity's."""
    law = Seed(params.controller)  # control/controllers.py: PWM = c·θ², clamped
    model = MotorModel(params.motor)

    def at(theta_deg: float) -> tuple[int, float]:
        """The law's PWM at this lean, and the motor's torque with the wheel at rest."""
        cmd = law.update(Estimate(theta_deg * DEG, 0.0, 0.0), 0.0)
        model.set_pins(cmd.in1, cmd.in2, cmd.pwm)
        return cmd.pwm, model.net_torque(0.0)

    pwm, torque = at(lean_deg)
    gravity = params.bike.gravity_moment_nm * math.sin(lean_deg * DEG)
    held = stand(params, 5.0, 0.5)
    # The lean where the law's torque (wheel at rest) first matches gravity's.
    balance = math.nan
    for k in range(1, 3001):
        th = k * 0.01
        if at(th)[1] >= params.bike.gravity_moment_nm * math.sin(th * DEG):
            balance = th
            break
    return RunResult({"pwm": pwm, "motor_torque_nm": torque, "gravity_torque_nm": gravity,
                      "ratio": torque / gravity, "balance_lean_deg": balance,
                      **{f"run_{k}": v for k, v in held.values.items()}},
                     held.series)


def push_response(params: LabParams, impulse_ns: float = 0.05, seconds: float = 4.0) -> RunResult:
    """Standing still, pushed at t = 1 s: settle time, overshoot, wheel."""
    s, rec = _stand(params, seconds, 0.0, ((1.0, impulse_ns),))
    t = np.array(rec["t_s"])
    lean = np.array(rec["lean_deg"])
    after = lean[t >= 1.0]
    sign = 1.0 if impulse_ns >= 0 else -1.0
    peak = float(np.max(sign * after)) if len(after) else 0.0
    back = float(np.max(-sign * after)) if len(after) else 0.0
    ts, ys = thin(rec["t_s"], rec["lean_deg"])
    return RunResult({
        "survived": not s.fell, "settle_time_s": s.settle_time_s if s.settle_time_s is not None
        else math.inf, "peak_deg": peak, "overshoot_deg": max(back, 0.0),
        "overshoot_pct": 100.0 * max(back, 0.0) / peak if peak > 0 else 0.0,
        "peak_wheel_fraction": s.peak_abs_wheel_speed_rad_s / params.motor.no_load_speed_rad_s,
        "impulse_ns": impulse_ns}, {"t_s": ts, "lean_deg": ys})


def lqr(params: LabParams, impulse_ns: float = 0.08) -> RunResult:
    """The LQR design for the student's weights, and a push on the bike running it."""
    design = lqr_design(params)
    poles = sorted(design["poles"], key=lambda z: z.real)
    p = with_patch(params, {"controller": {"kind": "lqr"}})
    pr = push_response(p, impulse_ns)
    k1, k2, k3 = design["gains"]
    return RunResult({"k_lean": k1, "k_rate": k2, "k_wheel": k3,
                      "fastest_pole": poles[0].real, "slowest_pole": poles[-1].real,
                      **pr.values}, pr.series)


def recovery(params: LabParams) -> RunResult:
    """The largest push the student's gains catch (bisection), beside the bound τ_max/(J_p·λ)."""
    d = params.derived()
    jp, h = d["pivot_inertia_kgm2"], params.bike.wheel_axle_height_m
    limit = d["recovery_limit_rad_s"]
    lo, hi = 0.0, 2.0 * limit * jp / h
    for _ in range(9):
        mid = 0.5 * (lo + hi)
        s, _ = _stand(params, 3.0, 0.0, ((0.5, mid),))
        lo, hi = (mid, hi) if not s.fell else (lo, mid)
    rate = lo * h / jp
    return RunResult({"max_impulse_ns": lo, "max_rate_rad_s": rate, "limit_rad_s": limit,
                      "fraction": rate / limit,
                      "limit_impulse_ns": limit * jp / h})


def estimator_bench(params: LabParams, seconds: float = 8.0) -> RunResult:
    """A standing bike pushed four times; the student's estimator fed its recorded IMU
    counts beside the truth. Also the gravity-only and gyro-only estimates, for comparison.

    The bike is balanced by the default brain, so a poor estimator under test cannot
    make it fall: the estimator is judged on the same motion every time.
    """
    base = LabParams(bike=params.bike, motor=params.motor, sensors=params.sensors,
                     physics=params.physics)
    bike = SimBike.from_params(base, seed=11, lean_deg=0.0)
    pushes = [(1.5, 0.03), (3.0, -0.04), (4.5, 0.03), (6.0, -0.03)]

    def brain_for(patch: dict[str, Any]) -> Brain:
        p = apply_patch(params, {"estimator": patch}) if patch else params
        return Brain(brain_config(p, bike.calibration))

    tested = {"student": brain_for({}), "gravity": brain_for({"kind": "gravity"}),
              "gyro": brain_for({"kind": "gyro"})}
    truth: list[float] = []
    est: dict[str, list[float]] = {k: [] for k in tested}
    t: list[float] = []
    dt = bike.dt_control
    plant = bike.plant
    for _ in range(round(seconds / dt)):
        while pushes and pushes[0][0] <= plant.t_s + 1e-9:
            plant.push(pushes.pop(0)[1])
        sample = plant.read()
        for name, b in tested.items():
            b.update(sample, dt)
            est[name].append(math.degrees(b.lean_rad))
        cmd = bike.brain.update(sample, dt)
        plant.command(cmd.in1, cmd.in2, cmd.pwm)
        plant.advance(bike.steps_per_control)
        truth.append(math.degrees(plant.state().lean_rad))
        t.append(plant.t_s)
    # The estimate made from a period's samples describes the start of that period.
    tr = np.array([0.0, *truth[:-1]])
    tt = np.array(t)
    out: dict[str, Any] = {}
    for name, e in est.items():
        err = np.array(e) - tr
        busy = tt >= 1.0  # after the boot transient
        out[f"{name}_rms_deg"] = float(np.sqrt(np.mean(err[busy] ** 2)))
    s = np.array(est["student"])
    quiet = (tt >= 0.5) & (tt < 1.5)
    e_q = s[quiet] - tr[quiet]
    out["noise_deg"] = float(np.std(e_q))
    # Lag: the delay that best lines the estimate up with the truth through the pushes.
    busy = tt >= 1.4
    best, lag = math.inf, 0
    for k in range(0, 80):
        d = s[busy][k:] - tr[busy][: len(s[busy]) - k]
        v = float(np.mean(d**2))
        if v < best:
            best, lag = v, k
    out["lag_ms"] = lag * dt * 1000.0
    out["rms_deg"] = out["student_rms_deg"]
    out["estimator"] = params.estimator.kind
    ts, ys = thin(t, truth)
    _, es = thin(t, est["student"])
    return RunResult(out, {"t_s": ts, "lean_deg": ys, "estimate_deg": es})


def lowpass_bench(params: LabParams, step_deg: float = 5.0) -> RunResult:
    """The gravity angle of a board in a jig, still, then tilted by ``step_deg``: its noise
    while still and how long it takes to show 90% of the tilt, with the student's α."""
    p = apply_patch(params, {"estimator": {"kind": "gravity"}})
    cal = experiments.run_calibration(p, 200, seed=3).calibration()
    brain = Brain(brain_config(p, cal))
    board = Gy80(p.bike, p.sensors, np.random.default_rng(4))
    rate = p.controller.rate_hz
    dt = 1.0 / rate
    est: list[float] = []
    for k in range(2 * rate):
        board.at_rest(step_deg * DEG if k >= rate else 0.0)
        board.sample_gyro(0.0)
        brain.update(ImuSample(board.accel, board.gyro, board.mag, 0), dt)
        est.append(math.degrees(brain.lean_rad))
    e = np.array(est)
    still = e[rate // 2: rate]
    base = float(np.mean(still))
    after = e[rate:] - base
    reached = np.nonzero(after >= 0.9 * step_deg)[0]
    rise = (float(reached[0]) + 1) * dt * 1000.0 if len(reached) else math.inf
    bench = estimator_bench(p)
    t = [round(k * dt, 4) for k in range(len(est))]
    return RunResult({"noise_deg": float(np.std(still)), "rise_ms": rise,
                      "alpha": p.estimator.accel_lowpass_alpha,
                      "push_rms_deg": bench.values["rms_deg"]},
                     {"t_s": t, "estimate_deg": [round(v, 4) for v in est]})


def dcm_mag(params: LabParams) -> RunResult:
    """The DCM estimator with the student's weights, with and without the magnetometer."""
    p = apply_patch(params, {"estimator": {"kind": "dcm"}})
    a = estimator_bench(p)
    b = estimator_bench(apply_patch(p, {"estimator": {"dcm_mag_weight": 0.0}}))
    c = estimator_bench(apply_patch(p, {"estimator": {"dcm_mag_weight": 0.5}}))
    v = dict(a.values)
    v["rms_without_mag_deg"] = b.values["rms_deg"]
    v["rms_with_mag_deg"] = c.values["rms_deg"]
    v["mag_effect_deg"] = abs(c.values["rms_deg"] - b.values["rms_deg"])
    v["s_m"] = p.estimator.dcm_mag_weight
    return RunResult(v, a.series)
