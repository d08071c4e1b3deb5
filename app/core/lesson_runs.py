"""The lessons' experiments: what the server measures on a student's own bike.

Each experiment is a pure function of the student's parameter set (and a few arguments
the lesson file gives), run headless on a fresh ``SimBike`` or on the document's bench
procedures, and returns plain numbers (``values``) and, where there is something to
look at, curves (``series``). A lesson's checks compare these numbers with what the
student entered or with bounds; nothing here decides pass or fail.

``EXPERIMENTS`` names them for lesson files, with the value names each one returns, so a
lesson that refers to a value an experiment does not give is refused when it is loaded.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from app.core import experiments
from app.core.params import LabParams, apply_patch
from app.core.simbike import SimBike, boot_calibration, brain_config, lqr_design, run
from control.brain import Brain
from control.calibration import Calibration, gyro_still
from sim.imu import Gy80, ImuSample
from sim.motor import PWM_MAX, MotorModel, bridge_mode
from sim.reference import fall_time_s

DEG = math.pi / 180.0


@dataclass
class RunResult:
    values: dict[str, Any]
    series: dict[str, list[float]] = field(default_factory=dict)


@dataclass(frozen=True)
class Experiment:
    fn: Callable[..., RunResult]
    values: tuple[str, ...]
    description: str


def _with(params: LabParams, patch: dict[str, Any] | None) -> LabParams:
    return apply_patch(params, patch) if patch else params


def _thin(t: list[float], y: list[float], points: int = 300) -> tuple[list[float], list[float]]:
    k = max(1, len(t) // points)
    return [round(v, 5) for v in t[::k]], [round(v, 5) for v in y[::k]]


# ---- 1: the inverted pendulum falls ----------------------------------------------------
def drop(params: LabParams, lean0_deg: float = 5.0, lean1_deg: float = 30.0,
         other: dict | None = None) -> RunResult:
    """Controller off, released at rest at ``lean0_deg``: the time to reach ``lean1_deg``
    (and, with ``other``, the same for the bike with that patch, for comparison)."""
    p = _with(params, {"controller": {"kind": "off"}})
    bike = SimBike(p, seed=1, lean_deg=lean0_deg)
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
    ts, ys = _thin(t, lean)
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


# ---- 2: the motor's step response ----------------------------------------------------
def motor_step(params: LabParams, volts: float = 10.0) -> RunResult:
    r = experiments.run_step_response(params.motor, params.bike.wheel_spin_inertia_kgm2, volts)
    m = params.motor
    return RunResult(
        {"time_constant_s": r.time_constant_s, "final_speed_rad_s": r.final_speed_rad_s,
         "document_final_speed": r.document_final_speed, "volts": r.volts,
         "stall_current_a": r.volts / m.resistance_ohm,
         "follows_consistent": r.follows == "consistent"},
        {"t_s": list(r.t_s), "omega_rad_s": [round(v, 4) for v in r.simulated_rad_s]})


# ---- 3: the H-bridge: coast against brake -----------------------------------------------
def _spin_down(params: LabParams, in1: int, in2: int, pwm: int, dt: float = 1e-3,
               fraction: float = 0.1, limit_s: float = 30.0) -> tuple[float, float]:
    """Spin the wheel (frame held) to full speed, then set the pins; time to ``fraction``."""
    inertia = params.bike.wheel_spin_inertia_kgm2
    model = MotorModel(params.motor)
    omega0 = params.motor.no_load_speed_rad_s
    model.set_pins(in1, in2, pwm)
    omega, t = omega0, 0.0
    while omega > fraction * omega0 and t < limit_s:
        half = omega + 0.5 * dt * model.net_torque(omega) / inertia
        omega += dt * model.net_torque(half) / inertia
        t += dt
    return t, omega0


def coast_brake(params: LabParams) -> RunResult:
    """Spin-down times to 10% of the no-load speed: EN low (coast) and IN1 = IN2 (brake)."""
    coast, omega0 = _spin_down(params, 1, 0, 0)
    brake, _ = _spin_down(params, 1, 1, PWM_MAX)
    return RunResult({"coast_s": coast, "brake_s": brake, "ratio": coast / brake,
                      "start_speed_rad_s": omega0})


def bridge(pins: str) -> str:
    """The L298's state for pins a student gives as "IN1 IN2 EN" (EN high = full duty)."""
    try:
        in1, in2, en = (int(v) for v in str(pins).split())
    except ValueError:
        raise ValueError(f"pins must be three 0/1 values 'IN1 IN2 EN', got {pins!r}") from None
    return bridge_mode(in1, in2, PWM_MAX if en else 0)


# ---- 4: the accelerometer's six positions -------------------------------------------------
def _held_lean_deg(params: LabParams, cal: Calibration, seed: int, n: int = 400) -> float:
    """The gravity lean a board held exactly upright reads with calibration ``cal``."""
    board = Gy80(params.bike, params.sensors, np.random.default_rng(seed))
    ys, zs = [], []
    for _ in range(n):
        board.at_rest(0.0)
        a = cal.accel_g(board.accel)
        ys.append(a[1])
        zs.append(a[2])
    return math.degrees(math.atan2(float(np.mean(ys)), float(np.mean(zs))))


def accel_six(params: LabParams, samples: float = 200) -> RunResult:
    run_ = experiments.run_calibration(params, int(samples), seed=7)
    bias_err = max(abs(a - b) for a, b in zip(run_.accel_bias, run_.true_accel_bias, strict=True))
    sens_err = max(abs(a - b) / b for a, b in zip(run_.accel_sensitivity,
                                                  run_.true_accel_sensitivity, strict=True))
    lsb = 256.0
    return RunResult({
        "bias_error_mg": bias_err / lsb * 1000.0,
        "sensitivity_error_pct": sens_err * 100.0,
        "uncalibrated_lean_deg": _held_lean_deg(params, Calibration(), seed=8),
        "calibrated_lean_deg": _held_lean_deg(params, run_.calibration(), seed=8),
        "samples": int(samples)})


# ---- 5: the gyro's bias and drift -------------------------------------------------------
def gyro_drift(params: LabParams, seconds: float = 10.0) -> RunResult:
    """A still board's rate integrated for ``seconds``, raw and after the still calibration."""
    rate = params.controller.rate_hz
    board = Gy80(params.bike, params.sensors, np.random.default_rng(5))
    n_cal = round(params.estimator.gyro_calibration_s * rate)
    cal_samples = []
    for _ in range(n_cal):
        board.sample_gyro(0.0)
        cal_samples.append(board.gyro)
    bias = gyro_still(cal_samples) if cal_samples else (0.0, 0.0, 0.0)
    raw_cal, with_cal = Calibration(), Calibration(gyro_bias=bias)
    dt = 1.0 / rate
    angle_raw = angle_cal = 0.0
    t, ys = [0.0], [0.0]
    for k in range(round(seconds * rate)):
        board.sample_gyro(0.0)
        angle_raw += raw_cal.gyro_rad_s(board.gyro)[0] * dt
        angle_cal += with_cal.gyro_rad_s(board.gyro)[0] * dt
        if k % 10 == 9:
            t.append((k + 1) * dt)
            ys.append(math.degrees(angle_raw))
    return RunResult({"drift_raw_dps": math.degrees(angle_raw) / seconds,
                      "drift_calibrated_dps": math.degrees(angle_cal) / seconds,
                      "calibration_s": params.estimator.gyro_calibration_s},
                     {"t_s": t, "estimate_deg": ys})


# ---- runs of the whole bike ------------------------------------------------------------
def _stand(params: LabParams, seconds: float, lean0_deg: float = 0.0,
           pushes: tuple[tuple[float, float], ...] = (), seed: int = 3) -> tuple[Any, dict]:
    bike = SimBike(params, seed=seed, lean_deg=lean0_deg)
    t: list[float] = []
    lean: list[float] = []
    wheel: list[float] = []

    def on(r) -> None:
        t.append(r.t_s)
        lean.append(r.lean_deg)
        wheel.append(r.wheel_speed_rad_s)

    s = run(bike, seconds, pushes, on_record=on)
    return s, {"t_s": t, "lean_deg": lean, "wheel_rad_s": wheel}


def stand(params: LabParams, seconds: float = 10.0, lean0_deg: float = 2.0,
          patch: dict | None = None) -> RunResult:
    """The student's bike released at ``lean0_deg``: does it stand ``seconds``?"""
    p = _with(params, patch)
    s, rec = _stand(p, seconds, lean0_deg)
    no_load = p.motor.no_load_speed_rad_s
    lean = np.abs(np.array(rec["lean_deg"]))
    late = lean[len(lean) // 2:] if len(lean) else lean
    ts, ys = _thin(rec["t_s"], rec["lean_deg"])
    _, ws = _thin(rec["t_s"], rec["wheel_rad_s"])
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
              other: dict | None = None) -> RunResult:
    """The student's bike and the same bike with ``other`` applied, side by side."""
    a = stand(params, seconds, lean0_deg)
    b = stand(params, seconds, lean0_deg, patch=other)
    v = {f"{k}": val for k, val in a.values.items()}
    v.update({f"other_{k}": val for k, val in b.values.items()})
    return RunResult(v, {"t_s": a.series["t_s"], "lean_deg": a.series["lean_deg"],
                         "other_lean_deg": b.series["lean_deg"]})


def seed_torque(params: LabParams, lean_deg: float = 1.0) -> RunResult:
    """The document's law at ``lean_deg``, wheel at rest: motor torque against gravity's."""
    c = params.controller
    pwm = min(round(c.seed_gain_pwm_deg2 * lean_deg * lean_deg),
              round(PWM_MAX * c.output_limit_pct / 100.0))
    model = MotorModel(params.motor)
    model.set_pins(1, 0, pwm)
    torque = model.net_torque(0.0)
    gravity = params.bike.gravity_moment_nm * math.sin(lean_deg * DEG)
    held = stand(params, 5.0, 0.5)
    # The lean where the law's torque (wheel at rest) first matches gravity's.
    limit_pwm = round(PWM_MAX * c.output_limit_pct / 100.0)
    balance = math.nan
    for k in range(1, 3001):
        th = k * 0.01
        pwm_k = min(round(c.seed_gain_pwm_deg2 * th * th), limit_pwm)
        model.set_pins(1, 0, pwm_k)
        if model.net_torque(0.0) >= params.bike.gravity_moment_nm * math.sin(th * DEG):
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
    ts, ys = _thin(rec["t_s"], rec["lean_deg"])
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
    p = _with(params, {"controller": {"kind": "lqr"}})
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
    bike = SimBike(base, seed=11, lean_deg=0.0)
    pushes = [(1.5, 0.03), (3.0, -0.04), (4.5, 0.03), (6.0, -0.03)]
    def brain_for(patch: dict) -> Brain:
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
        truth.append(math.degrees(plant.world.lean_rad))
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
    ts, ys = _thin(t, truth)
    _, es = _thin(t, est["student"])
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


def robot_readback(params: LabParams, robot=None) -> RunResult:
    """Reconnect the robot (a reset: only saved values survive it) and read its values."""
    if robot is None:
        raise ValueError("no robot link in this lab")
    if not robot.connected:
        raise ValueError("connect the robot (or the emulator) first")
    url, mode = robot.url, robot.mode
    robot.disconnect()
    robot.connect(url, mode)
    values = robot.robot_values()

    def num(name: str) -> float:
        try:
            return float(values[name]["value"])
        except (KeyError, ValueError):
            return math.nan

    c = params.controller
    return RunResult({"connected": robot.connected,
                      "robot_kp": num("controller.kp_nm_rad"),
                      "robot_kd": num("controller.kd_nm_s_rad"),
                      "robot_kw": num("controller.kw_nm_s_rad"),
                      "kp": c.kp_nm_rad, "kd": c.kd_nm_s_rad, "kw": c.kw_nm_s_rad})


EXPERIMENTS: dict[str, Experiment] = {}


_VALUES = {
    "drop": ("fall_time_s", "lambda_rad_s", "linear_prediction_s", "energy_prediction_s",
             "lean0_deg", "lean1_deg", "other_fall_time_s", "other_static_max_lean_deg"),
    "motor_step": ("time_constant_s", "final_speed_rad_s", "document_final_speed", "volts",
                   "stall_current_a", "follows_consistent"),
    "coast_brake": ("coast_s", "brake_s", "ratio", "start_speed_rad_s"),
    "accel_six": ("bias_error_mg", "sensitivity_error_pct", "uncalibrated_lean_deg",
                  "calibrated_lean_deg", "samples"),
    "gyro_drift": ("drift_raw_dps", "drift_calibrated_dps", "calibration_s"),
    "stand": ("stood", "stood_s", "max_abs_lean_deg", "min_abs_lean_late_deg",
              "peak_wheel_fraction", "kp_nm_rad", "kd_nm_s_rad", "kw_nm_s_rad", "controller",
              "seed_gain", "min_kp_nm_rad"),
    "push_response": ("survived", "settle_time_s", "peak_deg", "overshoot_deg",
                      "overshoot_pct", "peak_wheel_fraction", "impulse_ns"),
    "recovery": ("max_impulse_ns", "max_rate_rad_s", "limit_rad_s", "fraction",
                 "limit_impulse_ns"),
    "estimator_bench": ("student_rms_deg", "gravity_rms_deg", "gyro_rms_deg", "noise_deg",
                        "lag_ms", "rms_deg", "estimator"),
    "lowpass_bench": ("noise_deg", "rise_ms", "alpha", "push_rms_deg"),
    "robot_readback": ("connected", "robot_kp", "robot_kd", "robot_kw", "kp", "kd", "kw"),
}
_VALUES["stand_two"] = _VALUES["stand"] + tuple(f"other_{k}" for k in _VALUES["stand"])
_VALUES["seed_torque"] = ("pwm", "motor_torque_nm", "gravity_torque_nm", "ratio", "balance_lean_deg",
                          *(f"run_{k}" for k in _VALUES["stand"]))
_VALUES["lqr"] = ("k_lean", "k_rate", "k_wheel", "fastest_pole", "slowest_pole",
                  *_VALUES["push_response"])
_VALUES["dcm_mag"] = (*_VALUES["estimator_bench"], "rms_without_mag_deg", "rms_with_mag_deg",
                      "mag_effect_deg", "s_m")

for _name, _fn in (("drop", drop), ("motor_step", motor_step), ("coast_brake", coast_brake),
                   ("accel_six", accel_six), ("gyro_drift", gyro_drift), ("stand", stand),
                   ("stand_two", stand_two), ("seed_torque", seed_torque),
                   ("push_response", push_response), ("lqr", lqr), ("recovery", recovery),
                   ("estimator_bench", estimator_bench), ("lowpass_bench", lowpass_bench),
                   ("dcm_mag", dcm_mag),
                   ("robot_readback", robot_readback)):
    EXPERIMENTS[_name] = Experiment(_fn, _VALUES[_name], (_fn.__doc__ or "").split("\n")[0])


def run_experiment(name: str, params: LabParams, args: dict[str, Any], robot=None) -> RunResult:
    exp = EXPERIMENTS[name]
    if name == "robot_readback":
        return exp.fn(params, robot=robot, **args)
    return exp.fn(params, **args)


__all__ = ["EXPERIMENTS", "RunResult", "boot_calibration", "bridge", "run_experiment"]
