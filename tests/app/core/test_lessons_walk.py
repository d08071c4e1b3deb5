"""Every lesson walked end to end through the server's HTTP API (real uvicorn, a bike per
student): a scripted student who passes every check, and one who fails each check for
the right reason.

The scripted student works like a real one: predictions come from the physics and the
numbers the Parameters tab shows (``/api/params``, ``/api/params/derived``), readings
come from the curves a run returns, and parameters are changed with ``PATCH
/api/params``, never from the value the check compares with. The panel's Lessons tab
calls the same ``LessonBook`` methods as these routes.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import httpx
import numpy as np
import pytest
from labclient import browser

from app.core.params import LabParams
from app.robot.fakebot import FakeBot
from sim.reference import PlantParams, linear_model

TOKEN = "Lz4-qWn8_Vt3mRk6YpXc2HsJ"
pytestmark = pytest.mark.timeout(600)


@pytest.fixture(scope="module")
def server(server_factory):
    return server_factory(mode="per_student", token=TOKEN, trust_loopback=False,
                          max_sessions=80, max_bikes_per_client=80)


class Student:
    """One browser: a seat cookie, then its own bike with its first change."""

    def __init__(self, srv, client: httpx.Client | None = None) -> None:
        self.c = client or browser(srv)
        self.lesson = ""

    def start(self, name: str) -> None:
        self.lesson = name
        r = self.c.post(f"/api/lessons/{name}/start")
        assert r.status_code == 200, r.text

    def patch(self, tree: dict) -> None:
        r = self.c.patch("/api/params", json=tree)
        assert r.status_code == 200, r.text

    def params(self) -> dict:
        return self.c.get("/api/params").json()

    def derived(self) -> dict:
        return self.c.get("/api/params/derived").json()

    def enter(self, i: int, **values) -> dict:
        r = self.c.post(f"/api/lessons/{self.lesson}/steps/{i}/enter", json={"values": values})
        assert r.status_code == 200, r.text
        return r.json()

    def run(self, i: int) -> dict:
        r = self.c.post(f"/api/lessons/{self.lesson}/steps/{i}/run", timeout=60)
        assert r.status_code == 200, r.text
        return r.json()

    def check(self, i: int) -> dict:
        r = self.c.post(f"/api/lessons/{self.lesson}/steps/{i}/check", timeout=30)
        assert r.status_code == 200, r.text
        return r.json()

    def reset(self, i: int) -> dict:
        r = self.c.post(f"/api/lessons/{self.lesson}/steps/{i}/reset")
        assert r.status_code == 200, r.text
        return r.json()


def passes(view: dict) -> dict:
    failed = [r["message"] for r in view["results"] if not r["passed"]]
    assert view["passed"] and not failed, failed
    assert all(r["message"].startswith("pass: ") for r in view["results"])
    return view


def fails(view: dict, label: str, *words: str) -> dict:
    """The step failed, on ``label`` (and only there), saying ``words``."""
    bad = [r for r in view["results"] if not r["passed"]]
    assert not view["passed"]
    assert [r["label"] for r in bad] == [label], [r["message"] for r in bad]
    for w in words:
        assert w in bad[0]["message"], bad[0]["message"]
    return view


# ---- the physics a student works out ---------------------------------------------------------
def lam(s: Student) -> float:
    d = s.derived()
    return math.sqrt(d["gravity_moment_nm"] / d["pivot_inertia_kgm2"])


def read_tau(series: dict) -> tuple[float, float]:
    """Final speed and the time to 63% of it, read off a step-response curve."""
    t, w = np.array(series["t_s"]), np.array(series["omega_rad_s"])
    final = w[-1] / (1 - math.exp(-5))  # the run lasts 5 time constants
    return final, float(np.interp(0.632 * final, w, t))


def seed_ratio(s: Student, lean_deg: float = 1.0) -> float:
    p = s.params()
    m, c = p["motor"], p["controller"]
    duty = min(round(c["seed_gain_pwm_deg2"] * lean_deg**2), 255) / 255
    volts = duty * (m["battery_v"] - m["l298_drop_v"])
    current = min(volts / m["resistance_ohm"], m["current_limit_a"])
    return m["k_t_nm_a"] * current / (s.derived()["gravity_moment_nm"] * math.sin(math.radians(lean_deg)))


def uncalibrated_lean(s: Student) -> float:
    a = s.params()["sensors"]["accel"]
    ay = a["bias"]["y"] / 1000
    az = (1 + a["scale_error"]["z"] / 100) + a["bias"]["z"] / 1000
    return math.degrees(math.atan2(ay, az))


def rise_ms(alpha: float, rate_hz: float = 200) -> float:
    return math.ceil(math.log(0.1) / math.log(1 - alpha)) * 1000 / rate_hz


def poles_from(gains: tuple[float, float, float]) -> tuple[float, float]:
    """The closed loop's fastest and slowest poles on the model the lab designs on (the
    bearing drag included)."""
    p = LabParams()
    a, b = linear_model(PlantParams.of(p.bike, p.motor))
    z = np.linalg.eigvals(a + b @ np.array([gains]))
    return float(min(z.real)), float(max(z.real))


# ---- the passing student, lesson by lesson -------------------------------------------------------
def good_1(s: Student) -> None:
    s.start("01-falling")
    s.enter(0, fall_time_s=math.acosh(30 / 5) / lam(s))
    v = s.run(0)
    assert v["shown"]["fall_time_s"] > 0.2
    passes(s.check(0))
    s.enter(1, lambda_rad_s=lam(s))
    passes(s.check(1))


def good_2(s: Student) -> None:
    s.start("02-motor")
    v = s.run(0)
    final, tau = read_tau(v["series"])
    s.enter(0, omega_f=final, tau_s=tau)
    passes(s.check(0))
    m = s.params()["motor"]
    s.enter(1, document_value=m["k_t_nm_a"] * 10 / (m["k_e_v_s_rad"] * m["resistance_ohm"]),
            units="A: k_t/k_e has no units (both are V·s/rad) and V/R is a current")
    s.run(1)
    passes(s.check(1))


def good_3(s: Student) -> None:
    s.start("03-bridge")
    s.enter(0, forward="1 0 1", reverse="0 1 1", brake="1 1 1", coast="1 0 0")
    passes(s.check(0))
    s.enter(1, faster="brake")
    v = s.run(1)
    s.enter(1, ratio=v["shown"]["coast_s"] / v["shown"]["brake_s"])
    passes(s.check(1))


def good_4(s: Student) -> None:
    s.start("04-accelerometer")
    s.enter(0, uncal_lean_deg=uncalibrated_lean(s))
    s.run(0)
    passes(s.check(0))
    s.enter(1, samples=400)
    s.run(1)
    passes(s.check(1))


def good_5(s: Student) -> None:
    s.start("05-gyro")
    s.enter(0, drift_dps=s.params()["sensors"]["gyro"]["bias"]["x"])
    s.run(0)
    passes(s.check(0))
    s.patch({"estimator": {"gyro_calibration_s": 2.0}})
    s.run(1)
    passes(s.check(1))


def good_6(s: Student) -> None:
    s.start("06-lowpass")
    s.patch({"estimator": {"accel_lowpass_alpha": 0.18}})
    s.enter(0, rise_ms=rise_ms(0.18))
    s.run(0)
    passes(s.check(0))


def good_7(s: Student) -> None:
    s.start("07-complementary")
    s.patch({"estimator": {"complementary_alpha": 0.98}})
    s.enter(0, worst="gravity only")
    s.run(0)
    passes(s.check(0))


SM_RIGHT = ("almost nothing: the magnetometer fixes the heading (yaw), and gravity already "
            "fixes the lean")


def good_8(s: Student) -> None:
    s.start("08-dcm")
    s.patch({"estimator": {"dcm_accel_weight": 0.02}})
    s.enter(0, s_m=SM_RIGHT)
    s.run(0)
    passes(s.check(0))


WHY_RIGHT = ("near upright its torque (∝ θ²) is smaller than gravity's (∝ θ), so there is no "
             "restoring stiffness at small θ")


def good_9(s: Student) -> None:
    s.start("09-seed")
    ratio = seed_ratio(s)
    s.enter(0, ratio=ratio)
    s.run(0)
    passes(s.check(0))
    s.enter(1, balance_deg=1.0 / ratio, why=WHY_RIGHT)
    s.run(1)
    passes(s.check(1))


def good_10(s: Student) -> None:
    s.start("10-proportional")
    mgl = s.derived()["gravity_moment_nm"]
    s.enter(0, kp_bound=mgl)
    passes(s.check(0))
    s.patch({"controller": {"kp_nm_rad": round(1.05 * mgl, 2)}})
    s.run(1)
    passes(s.check(1))


def good_11(s: Student) -> None:
    s.start("11-damping")
    s.patch({"controller": {"kd_nm_s_rad": 0.31}})
    s.run(0)
    passes(s.check(0))


OUTCOME_FALLS = "falls: the wheel speeds up until the motor can give no more torque"


def good_12(s: Student) -> None:
    s.start("12-wheel")
    s.enter(0, outcome=OUTCOME_FALLS)
    s.run(0)
    passes(s.check(0))
    s.patch({"controller": {"kind": "pid_wheel", "kw_nm_s_rad": 0.001}})
    s.run(1)
    passes(s.check(1))


def good_13(s: Student) -> None:
    s.start("13-lqr")
    s.patch({"controller": {"lqr_max_torque_nm": 0.1}})
    v = s.run(0)
    fastest, slowest = poles_from((v["shown"]["k_lean"], v["shown"]["k_rate"], v["shown"]["k_wheel"]))
    s.enter(0, fastest=fastest, slowest=slowest)
    passes(s.check(0))


def bound(s: Student) -> float:
    d = s.derived()
    return d["max_motor_torque_nm"] / (d["pivot_inertia_kgm2"] * lam(s))


def good_14(s: Student) -> None:
    s.start("14-limit")
    s.enter(0, limit=bound(s))
    passes(s.check(0))
    s.patch({"controller": {"kp_nm_rad": 2.96, "kd_nm_s_rad": 0.31, "kw_nm_s_rad": 0.001}})
    s.run(1)
    passes(s.check(1))


EFFECT_RIGHT = "made it fall a little faster, but the motor can now hold a much larger lean"


def hold_deg(s: Student) -> float:
    d = s.derived()
    return math.degrees(math.asin(d["max_motor_torque_nm"] / d["gravity_moment_nm"]))


def good_16(s: Student) -> None:
    s.start("16-mechanics")
    s.enter(0, fall_time_s=math.acosh(6) / lam(s), hold_deg=hold_deg(s))
    s.run(0)
    passes(s.check(0))
    s.patch({"bike": {"ballast_height_m": 0.01}})
    s.enter(1, effect=EFFECT_RIGHT)
    v = s.run(1)
    assert v["shown"]["fall_time_s"] < v["shown"]["other_fall_time_s"]
    passes(s.check(1))


GOOD: dict[str, Callable[[Student], None]] = {
    "01-falling": good_1, "02-motor": good_2, "03-bridge": good_3, "04-accelerometer": good_4,
    "05-gyro": good_5, "06-lowpass": good_6, "07-complementary": good_7, "08-dcm": good_8,
    "09-seed": good_9, "10-proportional": good_10, "11-damping": good_11, "12-wheel": good_12,
    "13-lqr": good_13, "14-limit": good_14, "16-mechanics": good_16,
}


def test_a_student_passes_every_lesson_but_the_robot_in_order_on_one_bike(server):
    s = Student(server)
    for name, walk in GOOD.items():
        walk(s)
        summary = s.c.get("/api/lessons").json()["lessons"]
        mine = next(x for x in summary if x["name"] == name)
        assert mine["complete"], (name, mine)


# ---- the failing student: each check fails for its own reason --------------------------------
def bad_1_prediction(s):  # the e^(λt) slip instead of cosh
    s.start("01-falling")
    s.enter(0, fall_time_s=math.log(6) / lam(s))
    s.run(0)
    v = fails(s.check(0), "fall time 5° → 30°", "apart (allowed 5%)")
    assert v["hints"] and v["attempts"] == 1  # a failed try unlocks the first hint


def bad_1_lambda(s):
    s.start("01-falling")
    s.enter(1, lambda_rad_s=lam(s) ** 2)
    fails(s.check(1), "λ")


def bad_2_tau(s):  # read at half the final speed, not 63%
    s.start("02-motor")
    v = s.run(0)
    final, _ = read_tau(v["series"])
    t, w = np.array(v["series"]["t_s"]), np.array(v["series"]["omega_rad_s"])
    s.enter(0, omega_f=final, tau_s=float(np.interp(0.5 * final, w, t)))
    fails(s.check(0), "time constant τ_m")


def bad_2_omega(s):  # the document's value taken as the speed
    s.start("02-motor")
    v = s.run(0)
    _, tau = read_tau(v["series"])
    m = s.params()["motor"]
    s.enter(0, omega_f=m["k_t_nm_a"] * 10 / (m["k_e_v_s_rad"] * m["resistance_ohm"]), tau_s=tau)
    fails(s.check(0), "final speed ω_f")


def bad_2_units(s):
    s.start("02-motor")
    m = s.params()["motor"]
    s.enter(1, document_value=m["k_t_nm_a"] * 10 / (m["k_e_v_s_rad"] * m["resistance_ohm"]),
            units="rad/s: it is the no-load speed")
    s.run(1)
    fails(s.check(1), "its units", "is not right")


def bad_2_document(s):
    s.start("02-motor")
    s.enter(1, document_value=138.0,
            units="A: k_t/k_e has no units (both are V·s/rad) and V/R is a current")
    s.run(1)
    fails(s.check(1), "the document's ω_f")


def bad_3_pins(s, which: str, pins: str):
    s.start("03-bridge")
    right = {"forward": "1 0 1", "reverse": "0 1 1", "brake": "1 1 1", "coast": "1 0 0"}
    right[which] = pins
    s.enter(0, **right)
    fails(s.check(0), which, "is not right")


def bad_3_faster(s):
    s.start("03-bridge")
    s.enter(1, faster="coast")
    v = s.run(1)
    s.enter(1, ratio=v["shown"]["coast_s"] / v["shown"]["brake_s"])
    fails(s.check(1), "which is faster", "the measurement says brake")


def bad_3_ratio(s):
    s.start("03-bridge")
    s.enter(1, faster="brake")
    v = s.run(1)
    s.enter(1, ratio=v["shown"]["brake_s"] / v["shown"]["coast_s"])  # upside down
    fails(s.check(1), "ratio of the times")


def bad_4_sign(s):
    s.start("04-accelerometer")
    s.enter(0, uncal_lean_deg=-uncalibrated_lean(s))
    s.run(0)
    fails(s.check(0), "uncalibrated lean")


def bad_4_samples(s):
    s.start("04-accelerometer")
    s.enter(1, samples=1)
    s.run(1)
    v = s.check(1)
    bad = [r for r in v["results"] if not r["passed"]]
    assert [r["label"] for r in bad] == ["largest offset error", "calibrated lean, held upright"]
    assert "must be below 1 mg" in bad[0]["message"]


def bad_5_drift(s):
    s.start("05-gyro")
    s.enter(0, drift_dps=0.12)
    s.run(0)
    fails(s.check(0), "drift rate")


def bad_5_no_calibration(s):
    s.start("05-gyro")
    s.run(1)
    fails(s.check(1), "your bike stood 30 s", "it fell after", "calibration time 0 s")


def bad_6_noisy(s):
    s.start("06-lowpass")
    s.patch({"estimator": {"accel_lowpass_alpha": 0.5}})
    s.enter(0, rise_ms=rise_ms(0.5))
    s.run(0)
    fails(s.check(0), "noise while still", "must be below 0.06 °")


def bad_6_slow(s):
    s.start("06-lowpass")
    s.patch({"estimator": {"accel_lowpass_alpha": 0.05}})
    s.enter(0, rise_ms=rise_ms(0.05))
    s.run(0)
    fails(s.check(0), "90% of the step within", "must be below 100 ms")


def bad_6_prediction(s):
    s.start("06-lowpass")
    s.patch({"estimator": {"accel_lowpass_alpha": 0.18}})
    s.enter(0, rise_ms=5 / 0.18)  # one period over α: the wrong law
    s.run(0)
    fails(s.check(0), "your predicted 90% time")


def bad_7_alpha(s):
    s.start("07-complementary")
    s.enter(0, worst="gravity only")
    s.run(0)  # the set-up's α = 0.9 trusts gravity too much
    fails(s.check(0), "your filter's error", "α = 0.9")


def bad_7_worst(s):
    s.start("07-complementary")
    s.patch({"estimator": {"complementary_alpha": 0.98}})
    s.enter(0, worst="gyro only")
    s.run(0)
    fails(s.check(0), "worst alone", "the measurement says gravity only")


def bad_8_weights(s):
    s.start("08-dcm")  # the set-up's s_a = 0.3 lets every push through
    s.enter(0, s_m=SM_RIGHT)
    s.run(0)
    fails(s.check(0), "DCM error", "s_a = 0.3")


def bad_8_sm(s):
    s.start("08-dcm")
    s.patch({"estimator": {"dcm_accel_weight": 0.02}})
    s.enter(0, s_m="it removes the gyro's drift in lean")
    s.run(0)
    fails(s.check(0), "what s_m does")


def bad_9_ratio(s):  # forgot that PWM is out of 255
    s.start("09-seed")
    s.enter(0, ratio=seed_ratio(s) * 255)
    s.run(0)
    fails(s.check(0), "torque ratio at 1°")


def bad_9_balance(s):
    s.start("09-seed")
    s.enter(1, balance_deg=1.0, why=WHY_RIGHT)
    s.run(1)
    fails(s.check(1), "θ*")


def bad_9_why(s):
    s.start("09-seed")
    s.enter(1, balance_deg=1.0 / seed_ratio(s), why="the motor is too weak")
    s.run(1)
    fails(s.check(1), "why")


def bad_10_bound(s):
    s.start("10-proportional")
    d = s.derived()
    s.enter(0, kp_bound=d["gravity_moment_nm"] / d["pivot_inertia_kgm2"])  # λ², not m·g·l
    fails(s.check(0), "the bound m·g·l")


def bad_10_below(s):
    s.start("10-proportional")
    s.patch({"controller": {"kp_nm_rad": 0.5}})
    s.run(1)
    v = s.check(1)
    bad = {r["label"] for r in v["results"] if not r["passed"]}
    assert bad == {"stood 10 s", "your Kp against the bound"}, v["results"]
    assert "with Kp = 0.5 it fell after" in v["results"][0]["message"]


def bad_10_too_high(s):
    s.start("10-proportional")
    s.patch({"controller": {"kp_nm_rad": 1.5}})
    s.run(1)
    fails(s.check(1), "your Kp against the bound", "apart (allowed 10%)")


def bad_11_underdamped(s):
    s.start("11-damping")
    s.patch({"controller": {"kd_nm_s_rad": 0.12}})
    s.run(0)
    v = s.check(0)
    bad = {r["label"] for r in v["results"] if not r["passed"]}
    assert "survived the push" not in bad and "overshoot" in bad, v["results"]


def bad_11_falls(s):
    s.start("11-damping")  # Kd 0.02 from the set-up: it swings over
    s.run(0)
    v = s.check(0)
    assert not v["passed"] and not v["results"][0]["passed"], v["results"]
    assert "Kd = 0.02" in v["results"][0]["message"]


def bad_12_outcome(s):
    s.start("12-wheel")
    s.enter(0, outcome="stands: the PID holds the lean")
    s.run(0)
    fails(s.check(0), "what it did", "the measurement says falls")


def bad_12_lean_only(s):
    s.start("12-wheel")
    s.run(1)  # still pid: no wheel feedback
    v = s.check(1)
    assert not v["results"][0]["passed"] and "controller pid" in v["results"][0]["message"]


def bad_12_wrong_sign(s):
    s.start("12-wheel")
    s.patch({"controller": {"kind": "pid_wheel", "kw_nm_s_rad": -0.002}})
    s.run(1)
    v = s.check(1)
    assert not v["passed"], v["results"]


def bad_13_weak(s):
    s.start("13-lqr")  # the set-up's 0.01 N·m makes torque too dear
    v = s.run(0)
    fastest, slowest = poles_from((v["shown"]["k_lean"], v["shown"]["k_rate"], v["shown"]["k_wheel"]))
    s.enter(0, fastest=fastest, slowest=slowest)
    fails(s.check(0), "survived 0.075 N·s")


def bad_13_poles(s):
    s.start("13-lqr")
    s.patch({"controller": {"lqr_max_torque_nm": 0.1}})
    v = s.run(0)
    fastest, _ = poles_from((v["shown"]["k_lean"], v["shown"]["k_rate"], v["shown"]["k_wheel"]))
    s.enter(0, fastest=fastest, slowest=-lam(s))  # the open-loop pole, mirrored
    fails(s.check(0), "slowest pole")


def bad_14_bound(s):
    s.start("14-limit")
    s.enter(0, limit=bound(s) / lam(s))
    fails(s.check(0), "recovery bound")


def bad_14_gains(s):
    s.start("14-limit")
    s.patch({"controller": {"kp_nm_rad": 1.2, "kd_nm_s_rad": 0.1, "kw_nm_s_rad": 0.001}})
    s.run(1)
    fails(s.check(1), "share of the bound caught", "must be above 80")


def bad_16_hold(s):  # the held lean from the default bike's numbers, not this one's
    s.start("16-mechanics")
    d = LabParams().derived()
    s.enter(0, fall_time_s=math.acosh(6) / lam(s), hold_deg=d["static_max_lean_deg"])
    s.run(0)
    fails(s.check(0), "largest lean held")


def bad_16_not_lowered(s):
    s.start("16-mechanics")
    s.patch({"bike": {"ballast_height_m": 0.1}})
    s.enter(1, effect=EFFECT_RIGHT)
    s.run(1)
    v = s.check(1)
    bad = {r["label"] for r in v["results"] if not r["passed"]}
    assert bad == {"ballast height", "what lowering did"}, v["results"]


def bad_16_effect(s):
    s.start("16-mechanics")
    s.patch({"bike": {"ballast_height_m": 0.0}})
    s.enter(1, effect="made it fall more slowly")
    s.run(1)
    fails(s.check(1), "what lowering did", "the measurement says made it fall a little faster")


BAD = [bad_1_prediction, bad_1_lambda, bad_2_tau, bad_2_omega, bad_2_units, bad_2_document,
       lambda s: bad_3_pins(s, "forward", "0 1 1"), lambda s: bad_3_pins(s, "reverse", "1 1 1"),
       lambda s: bad_3_pins(s, "brake", "1 0 0"), lambda s: bad_3_pins(s, "coast", "1 1 1"),
       bad_3_faster, bad_3_ratio, bad_4_sign, bad_4_samples, bad_5_drift, bad_5_no_calibration,
       bad_6_noisy, bad_6_slow, bad_6_prediction, bad_7_alpha, bad_7_worst, bad_8_weights,
       bad_8_sm, bad_9_ratio, bad_9_balance, bad_9_why, bad_10_bound, bad_10_below,
       bad_10_too_high, bad_11_underdamped, bad_11_falls, bad_12_outcome, bad_12_lean_only,
       bad_12_wrong_sign, bad_13_weak, bad_13_poles, bad_14_bound, bad_14_gains,
       bad_16_hold, bad_16_not_lowered, bad_16_effect]


@pytest.mark.parametrize("walk", BAD, ids=[getattr(f, "__name__", "pins") + str(i)
                                           for i, f in enumerate(BAD)])
def test_a_student_fails_each_check_for_the_right_reason(server, walk):
    walk(Student(server))


def test_a_failed_step_is_reset_and_then_passed(server):
    s = Student(server)
    bad_1_prediction(s)
    with_run = s.c.post("/api/lessons/01-falling/steps/0/enter",
                        json={"values": {"fall_time_s": 0.26}})
    assert with_run.status_code == 409 and "reset this step" in with_run.json()["detail"]
    v = s.reset(0)
    assert v["inputs"] == {} and not v["ran"] and v["attempts"] == 0
    s.enter(0, fall_time_s=math.acosh(6) / lam(s))
    s.run(0)
    passes(s.check(0))


def test_bad_requests_change_nothing_and_say_why(server):
    s = Student(server)
    s.start("01-falling")
    r = s.c.post("/api/lessons/01-falling/steps/0/run")
    assert r.status_code == 409 and "commit your prediction first" in r.json()["detail"]
    for values, words in (({"fall_time_s": "soon"}, "not a number"),
                          ({"fall_time_s": -1}, "between 0 and 10"),
                          ({"nope": 1}, "no input 'nope'")):
        r = s.c.post("/api/lessons/01-falling/steps/0/enter", json={"values": values})
        assert r.status_code == 409 and words in r.json()["detail"], r.text
    assert s.c.get("/api/lessons/01-falling/steps/0").json()["inputs"] == {}
    assert s.c.post("/api/lessons/nope/start").status_code == 404
    assert s.c.post("/api/lessons/01-falling/steps/9/check").status_code == 409
    r = s.c.post("/api/lessons/01-falling/steps/0/enter", content='{"values": {"fall_time_s": 1e999}}',
                 headers={"content-type": "application/json"})
    assert r.status_code in (409, 422), r.text


def test_lesson_15_the_robot_emulator_keeps_only_saved_gains(server):
    """The teacher at the robot: write the tuned gains, SAVE, and the check reads them back
    after a reset of the emulator; unsaved gains do not survive it."""
    t = Student(server, httpx.Client(base_url=server.url, timeout=30,
                                     headers={"Authorization": f"Bearer {TOKEN}"}))
    t.start("15-robot")
    gains = {"kp_nm_rad": 3.2, "kd_nm_s_rad": 0.32, "kw_nm_s_rad": 0.0012}
    t.patch({"controller": {"kind": "pid_wheel", **gains}})
    t.run(0)
    passes(t.check(0))

    student = Student(server)
    student.start("15-robot")
    r = student.c.post("/api/lessons/15-robot/steps/1/run")
    assert r.status_code == 403 and "teacher" in r.json()["detail"]

    with FakeBot(transport="tcp", boot_s=0.1) as bot:
        r = t.c.post("/api/lessons/15-robot/steps/1/run")
        assert r.status_code == 200 or "connect the robot" in r.text  # no robot yet
        assert t.c.post("/api/robot/connect", json={"url": bot.url}).status_code == 200
        for name, value in gains.items():
            r = t.c.post("/api/robot/set", json={"name": f"controller.{name}", "value": value})
            assert r.status_code == 200, r.text
        t.run(1)  # reconnects: the robot resets, RAM is lost
        v = t.check(1)
        bad = {x["label"] for x in v["results"] if not x["passed"]}
        assert bad == {"Kp in force on the robot", "Kd in force on the robot",
                       "Kw in force on the robot"}, v["results"]
        assert "2.96" in v["results"][1]["message"]  # the EEPROM's Kp came back
        for name, value in gains.items():
            t.c.post("/api/robot/set", json={"name": f"controller.{name}", "value": value})
        assert t.c.post("/api/robot/save").json() == {"saved": True}
        t.run(1)
        passes(t.check(1))
        t.c.post("/api/robot/disconnect")


def test_the_teacher_grid_csv_and_assignment(server):
    teacher = httpx.Client(base_url=server.url, timeout=30,
                           headers={"Authorization": f"Bearer {TOKEN}"})
    s = Student(server)
    good_1(s)
    sid = s.c.get("/api/state").json()["session_id"]
    assert httpx.get(f"{server.url}/api/teacher/lessons").status_code == 401
    assert s.c.get("/api/teacher/lessons").status_code == 401
    grid = teacher.get("/api/teacher/lessons").json()
    row = next(r for r in grid["students"] if r["session_id"] == sid)
    assert row["cells"]["01-falling"] == {"passed": 2, "steps": 2, "complete": True}
    assert row["cells"]["02-motor"]["passed"] == 0
    csv = teacher.get("/api/teacher/lessons.csv")
    assert csv.headers["content-type"].startswith("text/csv")
    line = next(x for x in csv.text.splitlines() if sid in x)
    assert ",2/2,0/2," in line

    r = teacher.post("/api/teacher/lessons/assign", json={"name": "12-wheel", "lock": True})
    assert r.status_code == 200, r.text
    assert "bike.imu_offset_deg" in r.json()["locked"]
    assert s.params()["bike"]["imu_offset_deg"] == 1.0  # set up on every bike
    assert s.c.get("/api/lessons").json()["assigned"] == "12-wheel"
    r = s.c.patch("/api/params", json={"bike": {"imu_offset_deg": 0.0}})
    assert r.status_code == 403 and "locked" in r.text
    s.start("12-wheel")  # the lesson's own set-up still applies to a locked field
    assert teacher.post("/api/teacher/lessons/assign", json={"name": "nope"}).status_code == 404
    teacher.post("/api/teacher/lock", json={"fields": []})
    teacher.post("/api/teacher/lessons/assign", json={"name": None})


def test_every_lesson_prints_as_a_worksheet(server):
    c = httpx.Client(base_url=server.url, timeout=10)
    for x in c.get("/api/lessons").json()["lessons"]:
        r = c.get(f"/lessons/{x['name']}/print")
        assert r.status_code == 200 and r.headers["content-type"].startswith("text/html")
        assert f"Lesson {x['number']}: " in r.text and "<math" in r.text
        assert "Name:" in r.text and "Passes when" in r.text
    assert c.get("/lessons/nope/print").status_code == 404
