"""The notebook client (app/client.py) against a real server: uvicorn + viser on 127.0.0.1."""

from __future__ import annotations

import math

import pandas as pd
import pytest
from conftest import wait_for

from app.client import Lab, LabError, nested, peak_abs
from app.core.params import LabParams

TOKEN = "Zq8-tR4v_Lm2xW9pKc7Nd3Yh"


@pytest.fixture(scope="module")
def shared(server_factory):
    return server_factory()  # loopback is the teacher here, as on one's own laptop


@pytest.fixture(scope="module")
def guarded(server_factory):
    return server_factory(token=TOKEN, trust_loopback=False)


@pytest.fixture()
def lab(shared):
    with Lab(shared.url) as client:
        client.request("POST", "/api/preset", LabParams().model_dump(mode="json"))
        client.resume()
        client.reset(0.0)
        yield client


def test_dotted_names_become_a_nested_patch():
    assert nested({"controller.kp_nm_rad": 3, "controller__kd_nm_s_rad": 0.2, "bike.frame_mass_kg": 1}) \
        == {"controller": {"kp_nm_rad": 3, "kd_nm_s_rad": 0.2}, "bike": {"frame_mass_kg": 1}}


def test_set_by_dotted_name_in_both_spellings(lab):
    after = lab.set(controller__kp_nm_rad=3.0)
    assert after["controller"]["kp_nm_rad"] == 3.0
    lab.set(**{"controller.kd_nm_s_rad": 0.2, "controller.kp_nm_rad": 2.5})
    p = lab.params()
    assert p["controller"]["kd_nm_s_rad"] == 0.2 and p["controller"]["kp_nm_rad"] == 2.5
    with pytest.raises(ValueError, match="at least one"):
        lab.set()


def test_a_refused_write_carries_field_message_and_bounds_and_changes_nothing(lab):
    before = lab.params()
    with pytest.raises(LabError) as caught:
        lab.set(controller__kp_nm_rad=99.0, bike__frame_mass_kg=0.5)
    err = caught.value
    assert err.status == 422 and err.field == "controller.kp_nm_rad"
    assert err.bounds == (0.0, 10.0, "N·m/rad")
    assert "controller.kp_nm_rad" in err.message and "10" in err.message
    assert lab.params() == before
    with pytest.raises(LabError) as caught:
        lab.push(5.0)  # past the 1 N·s a push may be
    assert caught.value.status == 422 and caught.value.field == "impulse_ns"


def test_push_reset_state_and_telemetry(lab):
    s = lab.reset(lean_deg=2.0)
    assert s["lean_deg"] == pytest.approx(2.0, abs=0.05) and not s["fallen"]
    assert "lean_deg" in lab.push(0.02)
    wait_for(lambda: lab.state()["t_s"] > 0.6, 10, "the bike to run 0.6 s")
    df = lab.telemetry(seconds=0.5)
    assert isinstance(df, pd.DataFrame) and {"t_s", "lean_deg", "pwm_duty"} <= set(df.columns)
    assert len(df) >= 10 and df["t_s"].is_monotonic_increasing
    rows = lab.telemetry(seconds=0.5, frame=False)
    assert isinstance(rows, list) and isinstance(rows[0]["t_s"], float)
    assert isinstance(rows[0]["pwm_duty"], int)
    assert math.isfinite(peak_abs(df["lean_deg"])) and peak_abs([math.nan]) != peak_abs([math.nan])


def test_stream_iterates_over_the_telemetry_socket(lab):
    states = list(lab.stream(hz=20, seconds=1.0))
    assert 8 <= len(states) <= 30
    assert all("lean_deg" in s for s in states)
    assert states[-1]["t_s"] > states[0]["t_s"]
    with pytest.raises(LabError) as caught:
        list(lab.stream(hz=100, seconds=1.0))
    assert caught.value.status == 1008 and "hz" in caught.value.message


def test_without_the_token_the_teachers_routes_are_401_and_a_wrong_one_403(guarded):
    with Lab(guarded.url) as anon, pytest.raises(LabError) as caught:
        anon.bikes()
    assert caught.value.status == 401 and "token" in caught.value.message
    with Lab(guarded.url, token="not-the-token-at-all-123") as wrong, pytest.raises(LabError) as caught:
        wrong.bikes()
    assert caught.value.status == 403
    with Lab(guarded.url, token=TOKEN) as teacher:
        assert [b["session_id"] for b in teacher.bikes()] == ["main"]
        assert teacher.set(controller__kp_nm_rad=2.0)["controller"]["kp_nm_rad"] == 2.0


def test_a_student_may_not_change_the_shared_bike(guarded):
    with Lab(guarded.url) as student, pytest.raises(LabError) as caught:
        student.set(controller__kp_nm_rad=4.0)
    assert caught.value.status == 403
    assert Lab(guarded.url, token=TOKEN).params()["controller"]["kp_nm_rad"] != 4.0


def test_in_a_lab_with_a_bike_per_student_join_gives_a_bike_of_ones_own(server_factory):
    srv = server_factory(mode="per_student", token=TOKEN)
    with Lab(srv.url).join() as ada, Lab(srv.url).join() as bo:
        ada.set(controller__kp_nm_rad=4.0)
        bo.set(controller__kp_nm_rad=1.5)
        a, b = ada.state()["session_id"], bo.state()["session_id"]
        assert a != b and "main" not in (a, b)
        assert ada.params()["controller"]["kp_nm_rad"] == 4.0
        assert bo.params()["controller"]["kp_nm_rad"] == 1.5
        assert next(iter(ada.stream(hz=10, seconds=1.0)))["session_id"] == a
