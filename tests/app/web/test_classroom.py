"""A classroom server: a bike per student, the teacher's controls, and access control.

The server runs for real on 127.0.0.1 with ``trust_loopback`` off, so requests from this
machine count as students unless they carry the token, as a student's laptop would.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time

import httpx
import pytest
from conftest import wait_for
from labclient import browser, open_socket, student

from app.web.settings import Settings, SettingsError

TOKEN = "Qm7-vRt2xKp9_wLs4ZbN8hYc"


@pytest.fixture(scope="module")
def classroom(server_factory):
    # Every test student comes from 127.0.0.1: lift the per-address cap here.
    return server_factory(mode="per_student", token=TOKEN, trust_loopback=False,
                          max_sessions=30, max_bikes_per_client=30)


def teacher(srv) -> httpx.Client:
    return httpx.Client(base_url=srv.url, timeout=10, headers={"Authorization": f"Bearer {TOKEN}"})


def test_each_browser_gets_its_own_bike_and_a_reload_finds_it_again(classroom):
    a, b = student(classroom), student(classroom)
    ida = a.get("/api/state").json()["session_id"]
    idb = b.get("/api/state").json()["session_id"]
    assert ida != idb and "main" not in (ida, idb)
    assert a.get("/lab/").status_code == 200  # a reload
    assert a.get("/api/state").json()["session_id"] == ida
    a.close()
    b.close()


def test_one_students_slider_never_moves_another_students_bike(classroom):
    a, b = student(classroom), student(classroom)
    before_b = b.get("/api/params").json()
    r = a.patch("/api/params", json={"controller": {"kp_nm_rad": 1.0}})
    assert r.status_code == 200
    assert a.get("/api/params").json()["controller"]["kp_nm_rad"] == 1.0
    assert b.get("/api/params").json() == before_b
    a.post("/api/push", json={"impulse_ns": 0.05})
    time.sleep(0.15)
    assert abs(b.get("/api/state").json()["lean_deg"]) < 0.5
    a.close()
    b.close()


def test_teacher_routes_need_the_token(classroom):
    with httpx.Client(base_url=classroom.url, timeout=10) as anon:
        assert anon.get("/api/teacher/sessions").status_code == 401
        wrong = anon.get("/api/teacher/sessions", headers={"Authorization": "Bearer nope-nope-nope"})
        assert wrong.status_code == 403
        assert anon.post("/api/teacher/reset-all").status_code == 401
        assert anon.post("/api/teacher/lock", json={"fields": []}).status_code == 401
        assert anon.post("/api/teacher/login", json={"token": "wrong"}).status_code == 403
    with teacher(classroom) as t:
        rows = t.get("/api/teacher/sessions").json()
        assert any(r["session_id"] == "main" for r in rows)


def test_teacher_login_cookie_makes_a_browser_the_teacher(classroom):
    with httpx.Client(base_url=classroom.url, timeout=10) as c:
        assert c.post("/api/teacher/login", json={"token": TOKEN}).status_code == 204
        assert TOKEN not in str(c.cookies.get("bikelab_teacher"))
        assert c.get("/api/teacher/sessions").status_code == 200


def test_an_api_caller_with_a_seat_gets_a_bike_with_its_first_change(classroom):
    n = len(classroom.lab.registry)
    with httpx.Client(base_url=classroom.url, timeout=10) as anon:  # no seat: the shared bike
        assert anon.post("/api/push", json={"impulse_ns": 0.01}).status_code == 200
        assert anon.get("/api/state").json()["session_id"] == "main"
        assert len(classroom.lab.registry) == n
    c = browser(classroom)  # the lab page gave it a seat, not yet a bike
    assert c.get("/api/state").json()["session_id"] == "main"
    assert len(classroom.lab.registry) == n
    assert c.post("/api/push", json={"impulse_ns": 0.01}).status_code == 200
    mine = c.get("/api/state").json()["session_id"]
    assert mine != "main" and len(classroom.lab.registry) == n + 1
    c.post("/api/push", json={"impulse_ns": 0.01})
    assert c.get("/api/state").json()["session_id"] == mine
    c.close()


def test_reading_state_stays_open(classroom):
    with httpx.Client(base_url=classroom.url, timeout=10) as anon:
        assert anon.get("/api/state").status_code == 200
        assert anon.get("/api/health").status_code == 200
        assert anon.get("/api/params").status_code == 200


def test_locked_parameters_are_refused_for_students_but_not_the_teacher(classroom):
    a = student(classroom)
    with teacher(classroom) as t:
        r = t.post("/api/teacher/lock", json={"fields": ["controller.kp_nm_rad"]})
        assert r.status_code == 200 and r.json()["locked"] == ["controller.kp_nm_rad"]
        try:
            before = a.get("/api/params").json()
            refused = a.patch("/api/params", json={"controller": {"kp_nm_rad": 2.0}})
            assert refused.status_code == 403 and "locked" in refused.json()["detail"]
            assert a.get("/api/params").json() == before
            ok = a.patch("/api/params", json={"controller": {"kd_nm_s_rad": 0.3}})
            assert ok.status_code == 200
            assert t.post("/api/teacher/lock", json={"fields": ["no.such"]}).status_code == 422
        finally:
            t.post("/api/teacher/lock", json={"fields": []})
    a.close()


def test_broadcast_reaches_every_bike_and_a_bad_preset_changes_none(classroom):
    a, b = student(classroom), student(classroom)
    with teacher(classroom) as t:
        r = t.post("/api/teacher/broadcast",
                   json={"params": {"bike": {"ballast_mass_kg": 0.25}}, "challenge": "Keep it up"})
        assert r.status_code == 200
        assert a.get("/api/params").json()["bike"]["ballast_mass_kg"] == 0.25
        assert b.get("/api/params").json()["bike"]["ballast_mass_kg"] == 0.25
        bad = t.post("/api/teacher/broadcast", json={"params": {"bike": {"ballast_mass_kg": 99}}})
        assert bad.status_code == 422
        assert b.get("/api/params").json()["bike"]["ballast_mass_kg"] == 0.25
        assert t.post("/api/teacher/reset-all", json={"lean_deg": 1.0}).status_code == 200
        assert a.get("/api/state").json()["t_s"] < 1.0
    a.close()
    b.close()


def test_students_may_push_the_shared_bike_but_not_change_it(server_factory):
    srv = server_factory(mode="shared", token=TOKEN, trust_loopback=False)
    with httpx.Client(base_url=srv.url, timeout=10) as s:
        assert s.post("/api/push", json={"impulse_ns": 0.01}).status_code == 200
        before = s.get("/api/params").json()
        r = s.patch("/api/params", json={"controller": {"kp_nm_rad": 1.0}})
        assert r.status_code == 403
        assert s.post("/api/reset").status_code == 403
        assert s.post("/api/pause").status_code == 403
        assert s.get("/api/params").json() == before
    with teacher(srv) as t:
        assert t.patch("/api/params", json={"controller": {"kp_nm_rad": 1.0}}).status_code == 200


def test_cross_origin_changes_are_refused(classroom):
    a = student(classroom)
    r = a.post("/api/push", json={"impulse_ns": 0.01}, headers={"Origin": "http://elsewhere.test"})
    assert r.status_code == 403
    same = a.post("/api/push", json={"impulse_ns": 0.01},
                  headers={"Origin": classroom.url})
    assert same.status_code == 200
    a.close()


def test_new_sessions_past_the_cap_are_refused_with_a_clear_message(server_factory):
    srv = server_factory(mode="per_student", token=TOKEN, trust_loopback=False,
                         max_sessions=1)  # one student (the shared bike is not counted)
    first = student(srv)
    late = httpx.Client(base_url=srv.url, timeout=10)
    r = late.get("/lab/")
    assert r.status_code == 503 and "full" in r.text
    refused = late.post("/api/push", json={"impulse_ns": 0.01})
    assert refused.status_code == 503 and "full" in refused.json()["detail"]
    assert late.get("/api/state").json()["session_id"] == "main"  # reads stay open
    assert first.get("/api/state").status_code == 200
    first.close()
    late.close()


def test_idle_sessions_are_reaped_but_connected_ones_kept(classroom):
    registry = classroom.lab.registry
    a = student(classroom)
    sid = a.get("/api/state").json()["session_id"]
    registry.connected(sid, +1)
    assert sid not in registry.reap(now=time.monotonic() + 10 * registry.idle_s)
    registry.connected(sid, -1)
    assert sid in registry.reap(now=time.monotonic() + 10 * registry.idle_s)
    assert registry.get(sid) is None
    # The browser comes back after its bike was reaped: it gets a fresh one.
    assert a.get("/api/state").json()["session_id"] == "main"
    assert a.get("/lab/").status_code == 200
    open_socket(classroom, "/lab", a).close()
    fresh = a.get("/api/state").json()["session_id"]
    assert fresh not in (sid, "main")
    a.close()


@pytest.mark.parametrize("token", ["", "changeme", "short", "password1234", "aaaaaaaaaaaa"])
def test_a_public_bind_with_a_weak_token_is_refused(token):
    with pytest.raises(SettingsError):
        Settings(host="0.0.0.0", token=token).checked()


def test_a_public_bind_without_a_token_gets_a_generated_one():
    settings, generated = Settings(host="0.0.0.0").checked()
    assert generated and len(settings.token_value) >= 20


def test_serve_refuses_to_start_on_a_public_bind_with_the_default_token():
    env = dict(os.environ, BIKELAB_TOKEN="changeme")
    r = subprocess.run([sys.executable, "-m", "app.cli", "serve", "--host", "0.0.0.0", "--port", "1"],
                       env=env, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    assert "refusing" in r.stderr and "Traceback" not in r.stderr


def test_overload_slows_the_scenes_before_the_bikes(server_factory):
    srv = server_factory()
    lab3d = srv.lab.lab3d
    full = lab3d.rate_hz
    srv.lab.govern(new_overruns=3, busy_fraction=0.05)  # another program took the CPU
    assert lab3d.rate_hz == pytest.approx(full)
    srv.lab.govern(new_overruns=3, busy_fraction=0.3)
    assert lab3d.rate_hz == pytest.approx(0.75 * full)
    for _ in range(20):
        srv.lab.govern(new_overruns=1, busy_fraction=0.9)
    assert lab3d.rate_hz == pytest.approx(5.0)
    for _ in range(40):
        srv.lab.govern(new_overruns=0, busy_fraction=0.1)
    assert lab3d.rate_hz == pytest.approx(full)


# ---- a lesson's server side -------------------------------------------------------------
def test_the_projector_link_opens_the_students_own_bike_without_a_ghost(classroom):
    from labclient import LabProbe
    from labclient import teacher as signed_in

    a = student(classroom)
    assert a.patch("/api/params", json={"controller": {"kind": "pid", "kp_nm_rad": 1.2}}).status_code == 200
    public = a.get("/api/state").json()["session_id"]
    n = len(classroom.lab.registry)
    t = signed_in(classroom, TOKEN)
    page = t.get(f"/lab/?session={public}", follow_redirects=False)
    assert page.status_code == 307
    assert f"websocket=ws%3A%2F%2F127.0.0.1%3A{classroom.port}%2Flab%3Fsession%3D{public}" in (
        page.headers["location"])
    assert t.get(page.headers["location"]).status_code == 200
    assert t.get(f"/lab/?session={public}&view=projector&websocket=ws://127.0.0.1:{classroom.port}"
                 f"/lab?session%3D{public}%26view%3Dprojector").status_code == 200  # the page's own
    elsewhere = t.get(f"/lab/?session={public}&websocket=ws://evil.example/lab", follow_redirects=False)
    assert elsewhere.status_code == 307 and "evil" not in elsewhere.headers["location"]
    probe = LabProbe(classroom, f"/lab?session={public}", t)
    try:
        kp = probe.wait_for(lambda msgs: next((m for m in msgs if m["type"].startswith("Gui") and str(
            m.get("props", {}).get("label", "")).startswith("Lean gain Kp")), None))
        assert probe.gui_value(kp["uuid"]) == pytest.approx(1.2)
    finally:
        probe.close()
    assert len(classroom.lab.registry) == n  # no ghost bike
    a.close()
    t.close()


def test_a_late_joiner_gets_the_class_preset_and_challenge(classroom):
    with teacher(classroom) as t:
        r = t.post("/api/teacher/broadcast", json={"params": {"bike": {"ballast_mass_kg": 0.15}},
                                                   "challenge": "Survive a push"})
        assert r.status_code == 200
        late = student(classroom)
        try:
            assert late.get("/api/params").json()["bike"]["ballast_mass_kg"] == 0.15
            sid = late.get("/api/state").json()["session_id"]
            assert classroom.lab.registry.get(sid).challenge == "Survive a push"
            assert t.post("/api/teacher/undo").status_code == 200
            assert late.get("/api/params").json()["bike"]["ballast_mass_kg"] != 0.15
        finally:
            late.close()
            t.post("/api/teacher/restore-defaults")


def test_on_loopback_a_plain_lab_browser_is_a_student_and_the_teacher_signs_in(server_factory):
    srv = server_factory(mode="per_student", token=TOKEN, max_bikes_per_client=10)  # loopback trusted
    s = student(srv)
    assert s.get("/api/teacher/sessions").status_code == 401
    me = s.get("/api/teacher/me").json()
    assert me == {"signed_in": False, "must_sign_in": True, "mode": "per_student", "prefill": TOKEN}
    with teacher(srv) as t:
        t.post("/api/teacher/lock", json={"fields": ["controller.kp_nm_rad"]})
    r = s.patch("/api/params", json={"controller": {"kp_nm_rad": 2.0}})
    assert r.status_code == 403 and "locked" in r.json()["detail"]
    s.close()
    shared = server_factory(token=TOKEN)
    assert httpx.get(shared.url + "/api/teacher/me").json()["signed_in"] is True


def test_docs_are_served_with_local_swagger_assets(classroom):
    page = httpx.get(classroom.url + "/docs")
    assert page.status_code == 200 and "cdn" not in page.text.lower()
    for asset in ("swagger-ui-bundle.js", "swagger-ui.css"):
        assert f"/docs-assets/{asset}" in page.text
        r = httpx.get(f"{classroom.url}/docs-assets/{asset}")
        assert r.status_code == 200 and len(r.content) > 10000
    assert 'href="/api/telemetry.csv?seconds=60"' in httpx.get(classroom.url + "/").text


def test_names_show_in_the_class_table_not_the_secret(classroom):
    a = student(classroom)
    assert a.post("/api/me/name", json={"name": "  Ada   L. "}).status_code == 204
    assert a.post("/api/me/name", json={"name": ""}).status_code == 422
    assert a.post("/api/me/name", json={"name": 7}).status_code == 422
    me = a.get("/api/me").json()
    assert me["name"] == "Ada L." and me["role"] == "student"
    with teacher(classroom) as t:
        rows = {r["session_id"]: r for r in t.get("/api/teacher/sessions").json()}
    row = rows[me["session_id"]]
    assert row["name"] == "Ada L." and a.cookies.get("bikelab_seat") not in str(rows)
    for key in ("controller", "gains", "status", "balanced_s", "largest_push_survived_ns",
                "challenge_met", "idle_s"):
        assert key in row
    a.close()


def test_class_controls_and_what_a_reloaded_teacher_page_shows(classroom):
    a, b = student(classroom), student(classroom)
    with teacher(classroom) as t:
        fields = t.get("/api/teacher/fields").json()
        kp = next(f for f in fields if f["name"] == "controller.kp_nm_rad")
        assert kp["label"].startswith("Lean gain") and kp["group"]
        assert t.post("/api/teacher/lock", json={"fields": [kp["name"]]}).status_code == 200
        t.post("/api/teacher/challenge", json={"text": "Balance 1 s", "balance_s": 1.0})
        shown = t.get("/api/teacher/class").json()  # what a reload of /teacher shows
        assert shown["locked"] == [kp["name"]] and shown["challenge"]["text"] == "Balance 1 s"
        assert t.post("/api/teacher/pause-all").json()["sessions"] >= 3
        assert a.get("/api/state").json()["paused"] and b.get("/api/state").json()["paused"]
        t.post("/api/teacher/resume-all")
        assert not a.get("/api/state").json()["paused"]
        a.patch("/api/params", json={"controller": {"kd_nm_s_rad": 0.2}})
        assert t.post("/api/teacher/restore-defaults").status_code == 200
        assert a.get("/api/params").json()["controller"]["kd_nm_s_rad"] != 0.2
        t.post("/api/teacher/lock", json={"fields": []})
        t.post("/api/teacher/challenge", json={"text": ""})
    a.close()
    b.close()


def test_the_server_measures_who_met_the_challenge(classroom):
    a, b = student(classroom), student(classroom)
    b.patch("/api/params", json={"controller": {"kind": "off"}})  # this one falls
    with teacher(classroom) as t:
        t.post("/api/teacher/reset-all", json={"lean_deg": 0.0})
        b.post("/api/reset", json={"lean_deg": 10.0})
        t.post("/api/teacher/challenge", json={"text": "Survive 0.02 N·s", "balance_s": 2.0,
                                               "push_ns": 0.02})
        time.sleep(0.5)
        a.post("/api/push", json={"impulse_ns": 0.03})
        ida = a.get("/api/state").json()["session_id"]
        idb = b.get("/api/state").json()["session_id"]

        def met():
            rows = {r["session_id"]: r for r in t.get("/api/teacher/sessions").json()}
            return rows if rows[ida]["challenge_met"] else None

        rows = wait_for(met, timeout_s=10, what="the server to see the challenge met")
        assert rows[ida]["largest_push_survived_ns"] == pytest.approx(0.03, rel=0.05)
        assert rows[ida]["balanced_s"] >= 2.0
        assert not rows[idb]["challenge_met"] and rows[idb]["fallen"]
        t.post("/api/teacher/challenge", json={"text": ""})
    a.close()
    b.close()
