"""The firmware's host-compiled core agrees with the Python brain on the shared vectors.

The vectors (tests/vectors/brain_vectors.json) are raw samples and what control.brain made
of them. The C++ core runs in 32-bit float, so angles and torques are compared within a
float tolerance and the PWM duty within one step (rounding at a tie may differ).
"""

from __future__ import annotations

import json
import math
import subprocess
from pathlib import Path

import pytest
from conftest import load_vectors_module

from app.core.simbike import brain_config
from app.robot.table import robot_fields
from control.brain import Brain
from control.calibration import Calibration
from control.hw import BridgeCommand

_gen = load_vectors_module()
PATH, lab_for = _gen.PATH, _gen.lab_for
VECTORS = json.loads(Path(PATH).read_text())
CHOICES = {f.name: f.choices for f in robot_fields() if f.kind == "choice"}


def script_for(case: dict) -> list[str]:
    lines = []
    for name, value in case["params"].items():
        v = CHOICES[name].index(value) if name in CHOICES else value
        lines.append(f"V {name} {v!r}")
    c = case["calibration"]
    cal = [*c["accel_sensitivity"], *c["accel_bias"], *c["gyro_bias"]]
    lines.append("K " + " ".join(repr(x) for x in cal))
    for i, s in enumerate(case["samples"]):
        lines.append("T " + " ".join(str(x) for x in s) + f" {i * 5}")
    return lines


def test_selftest_bridge_ordering_and_number_round_trips(core_host):
    out = subprocess.run([str(core_host), "--selftest"], capture_output=True, text=True)
    assert out.returncode == 0, out.stdout
    assert "selftest ok" in out.stdout


@pytest.mark.parametrize("case", VECTORS["cases"], ids=lambda c: c["name"])
def test_core_matches_python_brain(run_script, case):
    out = [ln for ln in run_script(script_for(case)) if ln.startswith("C ")]
    assert len(out) == len(case["expected"])
    worst = 0.0
    for i, (line, exp) in enumerate(zip(out, case["expected"], strict=True)):
        f = line.split()
        in1, in2, pwm = int(f[1]), int(f[2]), int(f[3])
        lean, rate, wheel, torque, armed = float(f[4]), float(f[5]), float(f[6]), float(f[7]), int(f[8])
        e_lean, e_rate, e_wheel, e_torque, e_in1, e_in2, e_pwm, e_armed = exp
        near_cutoff = False
        worst = max(worst, abs(lean - e_lean))
        assert lean == pytest.approx(e_lean, abs=2e-5), f"step {i}: lean"
        assert rate == pytest.approx(e_rate, abs=1e-5), f"step {i}: lean rate"
        assert wheel == pytest.approx(e_wheel, rel=1e-4, abs=1e-3), f"step {i}: wheel speed"
        assert torque == pytest.approx(e_torque, rel=1e-3, abs=2e-5), f"step {i}: torque"
        if not near_cutoff:
            assert armed == e_armed, f"step {i}: armed"
        assert abs(pwm - e_pwm) <= 1, f"step {i}: pwm {pwm} vs {e_pwm}"
        if pwm > 1 and e_pwm > 1:
            assert (in1, in2) == (e_in1, e_in2), f"step {i}: direction"
    assert math.isfinite(worst)


@pytest.mark.parametrize("case", VECTORS["cases"], ids=lambda c: c["name"])
def test_python_brain_still_produces_the_vectors(case):
    """If control/ changes behaviour, the vectors (and so the firmware) must be regenerated."""
    lab = lab_for(case["params"])
    c = case["calibration"]
    cal = Calibration(tuple(c["accel_sensitivity"]), tuple(c["accel_bias"]), tuple(c["gyro_bias"]))
    brain = Brain(brain_config(lab, cal))

    class S:
        def __init__(self, r):
            self.accel, self.gyro, self.mag, self.encoder_count = (
                tuple(r[0:3]), tuple(r[3:6]), tuple(r[6:9]), r[9])

    for i, (raw, exp) in enumerate(zip(case["samples"], case["expected"], strict=True)):
        cmd = brain.update(S(raw), case["dt"])
        assert brain.lean_rad == pytest.approx(exp[0], abs=1e-12), f"step {i}"
        assert brain.torque_demand_nm == pytest.approx(exp[3], abs=1e-12), f"step {i}"
        assert cmd == BridgeCommand(exp[4], exp[5], exp[6]), f"step {i}"


def test_vectors_exercise_every_bridge_mode_and_the_cutoff():
    """The vectors are only worth something if they cover forward, reverse, coast and a cut."""
    seen = set()
    cut = False
    for case in VECTORS["cases"]:
        for e in case["expected"]:
            seen.add(BridgeCommand(e[4], e[5], e[6]).mode)
            cut |= e[7] == 0
    assert {"forward", "reverse", "coast"} <= seen
    assert cut
