"""The HTTP API against the real app: uvicorn + viser on 127.0.0.1, the loop running."""

from __future__ import annotations

import asyncio
import csv
import io
import json
import time

import httpx
import pytest
import websockets
from conftest import wait_for

from app.core.params import LabParams


@pytest.fixture()
def api(live_server):
    with httpx.Client(base_url=live_server.url, timeout=10) as client:
        # Each test starts from defaults, running, upright.
        client.post("/api/preset", json=json.loads(LabParams().model_dump_json()))
        client.post("/api/resume")
        client.post("/api/speed", json={"speed": 1.0})
        client.post("/api/reset", json={"lean_deg": 0.0})
        yield client


def test_health_reports_status_and_loop_statistics(api):
    body = api.get("/api/health").json()
    assert body["status"] == "ok"
    assert body["sessions"] == 1
    for key in ("achieved_hz", "p99_period_error_ms", "overruns"):
        assert key in body["loop"]
    assert body["loop"]["tick_hz"] == 200.0 and body["loop"]["ticks"] > 0
    assert set(body["scene"]) == {"views", "target_hz", "achieved_hz", "control_to_pose_ms_p95"}


def test_get_params_returns_the_full_set(api):
    body = api.get("/api/params").json()
    assert set(body) == {"bike", "motor", "sensors", "physics", "estimator", "controller", "safety",
                         "firmware"}
    assert body["controller"]["kind"] == "pid_wheel"
    assert body["physics"]["rate_hz"] == 1000


def test_patch_params_changes_one_field_and_returns_the_new_set(api):
    r = api.patch("/api/params", json={"controller": {"kp_nm_rad": 2.5}})
    assert r.status_code == 200
    assert r.json()["controller"]["kp_nm_rad"] == 2.5
    assert r.json()["controller"]["kd_nm_s_rad"] == LabParams().controller.kd_nm_s_rad
    assert api.get("/api/params").json()["controller"]["kp_nm_rad"] == 2.5


@pytest.mark.parametrize(
    ("body", "field"),
    [
        ({"controller": {"kp_nm_rad": "lots"}}, "controller.kp_nm_rad"),  # wrong type
        ({"controller": {"kp_nm_rad": 99.0}}, "controller.kp_nm_rad"),  # out of bounds
        ({"bike": {"frame_mass_kg": -1}}, "bike.frame_mass_kg"),  # out of bounds
        ({"controller": {"gain": 1.0}}, "controller.gain"),  # unknown field
        ({"nonsense": {"a": 1}}, "nonsense"),  # unknown section
        ({"controller": {"kind": "magic"}}, "controller.kind"),  # not a choice
    ],
)
def test_patch_refuses_bad_bodies_with_422_naming_the_field_and_changes_nothing(api, body, field):
    before = api.get("/api/params").json()
    r = api.patch("/api/params", json=body)
    assert r.status_code == 422
    fields = [d["field"] for d in r.json()["detail"]]
    assert field in fields
    assert api.get("/api/params").json() == before


def test_patch_refuses_nan_and_infinity(api):
    before = api.get("/api/params").json()
    for literal in ("NaN", "Infinity", "-Infinity"):
        raw = '{"controller": {"kp_nm_rad": ' + literal + '}}'
        r = api.patch("/api/params", content=raw, headers={"content-type": "application/json"})
        assert r.status_code == 422, literal
        assert r.json()["detail"][0]["field"] == "controller.kp_nm_rad"
    assert api.get("/api/params").json() == before


def test_out_of_bounds_error_states_the_bounds(api):
    r = api.patch("/api/params", json={"controller": {"kp_nm_rad": 99.0}})
    d = r.json()["detail"][0]
    assert d["min"] == 0.0 and d["max"] == 10.0 and "N·m/rad" in d["msg"]


def test_rates_that_are_not_whole_multiples_are_refused(api):
    r = api.patch("/api/params", json={"physics": {"rate_hz": 1100}})
    # Each field is valid on its own: a rule between fields is a conflict, named in the message.
    assert r.status_code == 409 and "whole multiple" in r.json()["detail"][0]["msg"]
    assert api.get("/api/params").json()["physics"]["rate_hz"] == 1000


def test_a_wheel_too_light_for_the_physics_rate_is_a_conflict_with_the_way_out(api):
    r = api.patch("/api/params", json={"bike": {"wheel_radius_m": 0.02}})
    msg = r.json()["detail"][0]["msg"]
    assert r.status_code == 409 and "too light" in msg and "physics.rate_hz to 2800" in msg
    assert api.get("/api/params").json()["bike"]["wheel_radius_m"] == 0.06
    r = api.patch("/api/params", json={"bike": {"wheel_radius_m": 0.02},
                                       "physics": {"rate_hz": 2800}})
    assert r.status_code == 200
    api.patch("/api/params", json={"bike": {"wheel_radius_m": 0.06},
                                   "physics": {"rate_hz": 1000}})


def test_state_has_the_documented_fields(api):
    s = api.get("/api/state").json()
    for key in ("t_s", "lean_deg", "lean_est_deg", "wheel_speed_rad_s", "pwm_duty", "in1", "in2",
                "fallen", "paused"):
        assert key in s
    assert s["fallen"] is False


def test_push_moves_the_bike_in_its_sign_and_it_recovers(api):
    api.post("/api/reset", json={"lean_deg": 0.0})
    time.sleep(0.5)
    r = api.post("/api/push", json={"impulse_ns": 0.05})
    assert r.status_code == 200
    t_push = r.json()["state"]["t_s"]
    wait_for(lambda: api.get("/api/state").json()["t_s"] > t_push + 0.5, 10,
             "0.5 simulated seconds after the push")
    rows = list(csv.DictReader(io.StringIO(
        api.get("/api/telemetry.csv", params={"seconds": 1.0}).text)))
    peak = max(float(row["lean_deg"]) for row in rows
               if t_push <= float(row["t_s"]) <= t_push + 0.4)
    assert peak > 1.0  # positive impulse tips it to positive lean, within 0.4 simulated s
    wait_for(lambda: api.get("/api/state").json()["t_s"] > t_push + 2.9, 30,
             "3 simulated seconds after the push")
    s = api.get("/api/state").json()
    assert not s["fallen"] and abs(s["lean_deg"]) < 1.5


@pytest.mark.parametrize("body", [{"impulse_ns": "x"}, {"impulse_ns": 5.0}, {}, {"impulse_ns": 0.1, "x": 1}])
def test_bad_push_is_refused_and_nothing_moves(api, body):
    r = api.post("/api/push", json=body)
    assert r.status_code == 422
    assert api.get("/api/state").json()["push_force_n"] == 0.0


def test_reset_stands_the_bike_at_the_asked_lean(api):
    api.post("/api/pause")
    r = api.post("/api/reset", json={"lean_deg": 4.0})
    assert r.status_code == 200
    s = api.get("/api/state").json()
    assert s["lean_deg"] == pytest.approx(4.0) and s["t_s"] == 0.0
    assert api.post("/api/reset").status_code == 200  # body optional
    assert api.get("/api/state").json()["lean_deg"] == pytest.approx(0.0)
    assert api.post("/api/reset", json={"lean_deg": 120}).status_code == 422


def test_pause_stops_time_step_advances_exactly_and_resume_restarts(api):
    api.post("/api/pause")
    t0 = api.get("/api/state").json()["t_s"]
    time.sleep(0.2)
    assert api.get("/api/state").json()["t_s"] == t0
    r = api.post("/api/step", json={"periods": 4})
    assert r.json()["state"]["t_s"] == pytest.approx(t0 + 4 * 0.005)
    assert r.json()["state"]["paused"] is True
    api.post("/api/resume")
    assert wait_for(lambda: api.get("/api/state").json()["t_s"] > t0 + 0.1, 10,
                    "simulated time to run again")


def test_slow_motion_runs_simulated_time_slower(api):
    api.post("/api/speed", json={"speed": 0.2})
    w0 = time.monotonic()
    t0 = api.get("/api/state").json()["t_s"]
    time.sleep(1.0)
    dt = api.get("/api/state").json()["t_s"] - t0
    # Simulated time advances, at most a fifth as fast as the wall clock's (with margin; a
    # busy machine only slows it further).
    assert 0.0 < dt < 1.5 * 0.2 * (time.monotonic() - w0)
    assert api.post("/api/speed", json={"speed": 3}).status_code == 422


def test_telemetry_csv_has_the_recent_history(api):
    time.sleep(0.6)
    r = api.get("/api/telemetry.csv", params={"seconds": 0.5})
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/csv")
    rows = list(csv.DictReader(io.StringIO(r.text)))
    assert 80 <= len(rows) <= 110  # 0.5 s at 200 Hz
    times = [float(row["t_s"]) for row in rows]
    assert times == sorted(times)
    assert api.get("/api/telemetry.csv", params={"seconds": -1}).status_code == 422


def test_telemetry_websocket_streams_at_30_hz_or_more(live_server):
    async def take(n: int) -> list[dict]:
        url = live_server.url.replace("http", "ws") + "/api/telemetry?hz=40"
        async with websockets.connect(url) as ws:
            return [json.loads(await asyncio.wait_for(ws.recv(), 10)) for _ in range(n)]

    states = asyncio.run(take(41))
    assert all("lean_deg" in st for st in states)
    times = [st["t_s"] for st in states]
    # In order, at 30 or more a second of simulated time (the stream and the bike both
    # keep the wall clock's time; a loaded machine slows them alike).
    assert times == sorted(times), times
    assert (len(times) - 1) / (times[-1] - times[0]) >= 30.0, times


def test_preset_round_trip(api):
    api.patch("/api/params", json={"bike": {"ballast_mass_kg": 0.2}, "controller": {"kind": "lqr"}})
    saved = api.get("/api/preset")
    assert "attachment" in saved.headers["content-disposition"]
    preset = saved.json()
    api.post("/api/preset", json=json.loads(LabParams().model_dump_json()))
    assert api.get("/api/params").json()["controller"]["kind"] == "pid_wheel"
    r = api.post("/api/preset", json=preset)
    assert r.status_code == 200
    assert api.get("/api/params").json() == preset


def test_bad_preset_is_refused_like_patch(api):
    before = api.get("/api/params").json()
    bad = json.loads(json.dumps(before))
    bad["motor"]["resistance_ohm"] = -3
    assert api.post("/api/preset", json=bad).status_code == 422
    assert api.get("/api/params").json() == before


def test_unknown_route_is_404(api):
    assert api.get("/api/nothing").status_code == 404
    assert api.post("/api/launch").status_code == 404


def test_openapi_documents_the_parameter_bounds(api):
    spec = api.get("/openapi.json").json()
    assert "/api/params" in spec["paths"]
    assert api.get("/docs").status_code == 200
    text = json.dumps(spec)
    assert "kp_nm_rad" in text and "maximum" in text


def test_landing_page_and_lab_page_are_served(api):
    page = api.get("/")
    assert page.status_code == 200 and "Open the 3D lab" in page.text
    lab = api.get("/lab/")
    assert lab.status_code == 200 and "<html" in lab.text.lower()


def test_a_push_shows_in_the_telemetry_as_its_mean_force(api):
    api.post("/api/push", json={"impulse_ns": -0.02})
    time.sleep(0.3)
    rows = list(csv.DictReader(io.StringIO(
        api.get("/api/telemetry.csv", params={"seconds": 0.5}).text)))
    pushed = [float(r["push_force_n"]) for r in rows if float(r["push_force_n"]) != 0.0]
    # 0.02 N·s delivered within one 5 ms control period: a mean of 4 N, to the right.
    assert pushed and sum(pushed) * 0.005 == pytest.approx(-0.02, rel=1e-6)
