"""Status as an enum plus flags, decided once from a row and the link; words only at the edge."""

from __future__ import annotations

from dataclasses import replace

import pytest

from app.core.row import NAN, Row
from app.runtime.status import (
    Flags,
    Link,
    LinkInfo,
    Status,
    classify,
    flag_names,
    headline,
    render,
)

UPRIGHT = Row(t_s=1.0, lean_deg=0.5, lean_est_deg=0.4, gravity_lean_deg=0.3,
              lean_rate_deg_s=0.0, wheel_speed_rad_s=10.0, wheel_speed_est_rad_s=10.0,
              wheel_angle_rad=0.0, pwm_duty=40, in1=1, in2=0, motor_current_a=0.2,
              motor_torque_nm=0.01, torque_demand_nm=0.01, current_limited=0,
              push_force_n=0.0, armed=1, fallen=0, watchdog=0)
NO_LOAD = 138.0


def status(row: Row = UPRIGHT, **kw) -> tuple[Status, Flags]:
    kw.setdefault("controller_off", False)
    kw.setdefault("paused", False)
    return classify(row, no_load_speed_rad_s=NO_LOAD, **kw)


def test_upright_and_armed_is_balancing():
    assert status() == (Status.BALANCING, Flags.NONE)


def test_a_watchdog_stop_is_not_reported_as_a_tilt():
    st, _ = status(replace(UPRIGHT, armed=0, watchdog=1))
    assert st is Status.WATCHDOG_STOP
    assert "watchdog" in render(st) and "tilt" not in render(st)
    assert "watchdog" in headline(st) and "tilted" not in headline(st)
    assert status(replace(UPRIGHT, armed=0))[0] is Status.CUT_OFF


@pytest.mark.parametrize("link", [Link.LOST, Link.CONNECTING, Link.DOWN])
def test_a_robot_without_its_link_is_never_balancing(link):
    # A tune-mode robot's last row said armed and upright; the link is gone now.
    st, _ = status(link=LinkInfo(link, note="real robot"))
    assert st is not Status.BALANCING
    assert "BALANCING" not in headline(st)
    assert status(link=LinkInfo(Link.LOST))[0] is Status.LINK_LOST


def test_order_fallen_then_stopped_then_cut_then_off():
    assert status(replace(UPRIGHT, fallen=1, armed=0))[0] is Status.FALLEN
    assert status(link=LinkInfo(stopped=True))[0] is Status.STOPPED
    assert status(controller_off=True)[0] is Status.MOTOR_OFF


def test_flags_come_with_any_status_and_render_in_words():
    row = replace(UPRIGHT, wheel_speed_rad_s=0.95 * NO_LOAD, current_limited=1)
    st, fl = status(row, paused=True)
    assert st is Status.BALANCING
    assert fl == Flags.WHEEL_SATURATED | Flags.CURRENT_LIMIT | Flags.PAUSED
    names = flag_names(fl)
    assert names == ("wheel_saturated", "current_limit", "paused")
    assert render(st, names) == "balancing, wheel saturated, torque cut to the current limit, paused"
    assert headline(st, names).startswith("**BALANCING** · ⚠ wheel saturated")
    # An unknown true wheel speed (a real robot): the brain's is used.
    assert status(replace(UPRIGHT, wheel_speed_rad_s=NAN))[1] == Flags.NONE
    fast = replace(UPRIGHT, wheel_speed_rad_s=NAN, wheel_speed_est_rad_s=0.95 * NO_LOAD)
    assert status(fast)[1] == Flags.WHEEL_SATURATED


def test_every_status_has_words_and_a_headline():
    for st in Status:
        assert render(st) and headline(st)
