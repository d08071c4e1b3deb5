"""The contract every runner keeps under one Session: in-process, the bikes' worker process,
and the serial robot (fakebot on a real pseudo-terminal). The same commands, the same Row
fields, the same status rules, the same refusals."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import pytest
from conftest import wait_for

from app.core import actions
from app.core.params import LabParams, ParamError
from app.core.row import FIELDS, INDEX, WIDTH, Row
from app.robot.fakebot import FakeBot
from app.robot.runner import SerialRunner
from app.runtime.loop import RealTimeLoop
from app.runtime.runner import InProcessRunner, Runner
from app.runtime.session import Session, Unsupported
from app.runtime.status import Status, render
from control.calibration import Calibration

KINDS = ("in_process", "worker", "serial")
ALL_COMMANDS = {actions.Push, actions.Reset, actions.Pause, actions.Resume, actions.Step,
                actions.Speed, actions.SetParams, actions.SetCalibration}
KP = "controller.kp_nm_rad"


@dataclass
class Rig:
    kind: str
    session: Session
    extra: Any = None  # the fakebot and serial runner, for the robot


@pytest.fixture(params=KINDS)
def rig(request, worker):
    kind = request.param
    # Each the same way round: the runner first, then the Session over it.
    if kind == "in_process":
        s = Session(InProcessRunner(LabParams(), seed=5, lean_deg=1.0))
        loop = RealTimeLoop(lambda: [s])
        loop.start()
        yield Rig(kind, s)
        loop.stop()
    elif kind == "worker":
        s = Session(worker.runner(LabParams(), seed=5, lean_deg=1.0))
        yield Rig(kind, s)
        s.close()
    else:
        with FakeBot(transport="pty", boot_s=0.1) as bot:
            robot = SerialRunner(base_params=LabParams())
            Session(robot, session_id="robot")
            robot.connect(bot.url)
            try:
                yield Rig(kind, robot.session, (bot, robot))
            finally:
                robot.disconnect()


def advancing(s: Session, seconds: float = 0.3) -> bool:
    t0 = s.state().t_s
    return wait_for(lambda: s.state().t_s > t0 + seconds, timeout_s=5.0)


def test_every_runner_is_a_runner_and_answers_for_every_command(rig):
    runner = rig.session.runner
    assert isinstance(runner, Runner) and runner.kind == rig.kind
    # Each command is either taken or refused with a reason: none falls through.
    assert runner.capabilities | set(runner.refusals) >= ALL_COMMANDS
    assert not runner.capabilities & set(runner.refusals)
    assert actions.SetParams in runner.capabilities


def test_rows_have_the_row_fields_in_order_and_time_advances(rig):
    s = rig.session
    assert advancing(s)
    rows = s.history(0.3)
    assert rows.shape[1] == WIDTH == len(FIELDS) and len(rows) > 5
    t = rows[:, INDEX["t_s"]]
    assert np.all(np.diff(t) > 0)  # in order, none doubled
    row = Row.of(rows[-1])
    assert row.pwm_duty in range(256) and row.in1 in (0, 1) and row.in2 in (0, 1)
    assert math.isfinite(row.lean_est_deg) and math.isfinite(row.wheel_speed_est_rad_s)
    text = s.telemetry.to_csv(rows)
    assert text.splitlines()[0] == ",".join(FIELDS)
    if rig.kind == "serial":  # a real robot knows no true lean, wheel speed, torque, current
        for name in ("lean_deg", "wheel_speed_rad_s", "motor_torque_nm", "motor_current_a"):
            assert np.isnan(rows[:, INDEX[name]]).all(), name
        assert np.isfinite(rows[:, INDEX["lean_est_deg"]]).all()
    else:
        assert np.isfinite(rows).all()


def test_the_state_is_the_newest_row_and_its_status_words_are_rendered_from_the_enum(rig):
    s = rig.session
    assert advancing(s)
    st = s.state()
    assert isinstance(st.condition, Status)
    assert st.status == render(st.condition, st.flags, s.runner.link().note)
    assert st.condition is Status.BALANCING and st.armed
    assert abs(st.t_s - s.latest().t_s) < 0.5
    assert st.lean_est_deg == pytest.approx(s.latest().lean_est_deg, abs=5.0)
    assert st.session_id == s.id and st.params_version == s.params_version


def test_the_session_reads_pacing_and_parameters_from_its_runner(rig):
    s = rig.session
    assert s.runner.params == s.params  # it started from what the runner runs with
    assert (s.paused, s.speed) == (s.runner.paused, s.runner.speed) == (False, 1.0)
    if actions.Speed in s.runner.capabilities:
        s.set_speed(0.5)
        assert s.runner.speed == s.speed == 0.5 and s.state().speed == 0.5
        s.set_speed(1.0)
    heard = []
    s.subscribe(heard.append)
    s.unsubscribe(heard.append)
    s.update_params({"controller": {"kp_nm_rad": 2.9}})
    assert not heard  # unsubscribed: not told


def test_a_parameter_change_lands_and_a_bad_one_changes_nothing(rig):
    s = rig.session
    heard = []
    s.subscribe(heard.append)
    before, version = s.params, s.params_version
    with pytest.raises(ParamError):
        s.update_params({"controller": {"kp_nm_rad": float("nan")}})
    with pytest.raises(ParamError):
        s.update_params({"controller": {"kp_nm_rad": 1e9}})
    assert s.params == before and s.params_version == version
    s.update_params({"controller": {"kp_nm_rad": 3.0}})
    assert s.params.controller.kp_nm_rad == pytest.approx(3.0, rel=1e-3)
    assert s.params_version > version and heard
    assert s.state().params_version == s.params_version


@pytest.mark.parametrize("call", [
    lambda s: s.push(5.0), lambda s: s.push(float("nan")), lambda s: s.push(0.01, 2.0),
    lambda s: s.reset(90.0), lambda s: s.reset(float("inf")), lambda s: s.single_step(0),
    lambda s: s.single_step(10**6), lambda s: s.set_speed(2.0), lambda s: s.set_speed(0.0),
], ids=["push-big", "push-nan", "push-high", "reset-90", "reset-inf", "step-0", "step-huge",
        "speed-2", "speed-0"])
def test_bad_action_inputs_are_refused_alike_and_change_nothing(rig, call):
    s = rig.session
    version, paused, speed = s.params_version, s.paused, s.speed
    with pytest.raises(actions.ActionError) as err:
        call(s)
    assert "\n" not in str(err.value) and "from" in str(err.value)  # one line, the bounds
    assert (s.params_version, s.paused, s.speed) == (version, paused, speed)


def test_what_a_runner_cannot_do_is_refused_with_its_reason(rig):
    s = rig.session
    for command, reason in s.runner.refusals.items():
        call = {actions.Push: lambda: s.push(0.01), actions.Reset: lambda: s.reset(0.0),
                actions.Pause: s.pause, actions.Resume: s.resume,
                actions.Step: lambda: s.single_step(1), actions.Speed: lambda: s.set_speed(0.5),
                actions.SetCalibration: lambda: s.apply_calibration(s.calibration)}.get(command)
        if call is None:
            continue
        with pytest.raises(Unsupported, match=reason[:20]):
            call()
    assert not s.paused and s.speed == 1.0


def test_status_follows_what_happens_to_the_bike(rig):
    s = rig.session
    assert wait_for(lambda: s.state().condition is Status.BALANCING, timeout_s=5.0)
    if rig.kind == "serial":
        bot, robot = rig.extra
        robot.set_mode("stop")
        assert s.state().condition is Status.STOPPED
        robot.set_mode("tune")
        assert wait_for(lambda: s.state().condition is Status.BALANCING, timeout_s=5.0)
        bot.stop()  # the robot goes quiet: the link is lost, whatever the mode
        assert wait_for(lambda: s.state().condition is Status.LINK_LOST, timeout_s=6.0)
        assert s.state().status.startswith("link lost") and "BALANCING" not in s.state().status
    else:
        s.pause()
        assert s.state().paused and "paused" in s.state().flags
        assert s.runner.paused  # one copy: the Session reads the runner's
        t0 = s.state().t_s
        s.single_step(7)
        assert s.wait_until(t0 + 7 * s.dt_control, timeout_s=20.0)
        time.sleep(0.05)
        assert round((s.state().t_s - t0) / s.dt_control) == 7
        s.resume()
        s.reset(40.0)  # past the cut-off: the safety cuts the motor, then it lies down
        assert s.state().condition in (Status.CUT_OFF, Status.FALLEN)
        assert s.calibration.source
        assert wait_for(lambda: s.state().condition is Status.FALLEN, timeout_s=5.0)
        s.reset(1.0)
        assert wait_for(lambda: s.state().condition is Status.BALANCING, timeout_s=5.0)
        s.update_params({"controller": {"kind": "off"}})
        assert s.state().condition in (Status.MOTOR_OFF, Status.FALLEN)
        assert wait_for(lambda: s.state().condition is Status.FALLEN, timeout_s=5.0)


def test_a_push_reaches_the_rows_and_the_listeners(rig):
    s = rig.session
    if rig.kind == "serial":  # pushed by hand only
        with pytest.raises(Unsupported, match="nudge by hand"):
            s.push(0.03)
        return
    assert advancing(s, 0.2)
    heard = []
    s.subscribe(lambda x: heard.append(x.state().push_force_n))
    s.push(0.03)
    assert wait_for(lambda: heard, timeout_s=20.0) and heard[0] > 0
    assert wait_for(lambda: s.history(0.5)[:, INDEX["push_force_n"]].max()
                    * s.dt_control == pytest.approx(0.03, rel=1e-6), timeout_s=20.0)


def test_a_calibration_is_given_to_the_brain_where_the_runner_takes_it(rig):
    s = rig.session
    new = Calibration((250.0, 251.0, 252.0), (1.0, -2.0, 3.0), (0.5, 0.0, -0.5), source="test")
    if rig.kind == "serial":  # it calibrates itself
        with pytest.raises(Unsupported, match="calibrates itself"):
            s.apply_calibration(new)
        assert s.calibration.source == "robot"
        return
    s.apply_calibration(new)
    assert s.calibration == new
    with pytest.raises(ValueError):
        s.apply_calibration("not a calibration")
    assert advancing(s, 0.1)  # the brain runs on with it


def test_the_loop_keeps_time_by_the_clock_it_is_given_and_stops_from_inside_a_tick():
    now = [0.0]

    def sleep(s: float) -> None:
        now[0] += max(s, 0.0)

    class Counting:
        ticks = 0

        def tick(self, period: float) -> int:
            self.ticks += 1
            if self.ticks == 50:
                loop.stop()  # from the loop's own thread: it only asks
            return 0

    bike = Counting()
    loop = RealTimeLoop(lambda: [bike], tick_hz=200.0, clock=lambda: now[0], sleep=sleep)
    loop.start()
    assert wait_for(lambda: not loop.running, timeout_s=5.0)
    loop.stop()
    st = loop.stats()
    assert bike.ticks == st.ticks == 50 and st.overruns == 0
    # On the injected clock every tick met its deadline exactly.
    assert st.achieved_hz == pytest.approx(200.0, rel=1e-9)
    assert st.p99_period_error_ms == pytest.approx(0.0, abs=1e-9)
