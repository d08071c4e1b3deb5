"""The classroom server against other web pages, forged hosts and greedy clients.

Each test is one hole of the security review, tried against a real uvicorn on 127.0.0.1
as a hostile page or a student with a script would; loopback is untrusted where the case
needs a network client.
"""

from __future__ import annotations

import asyncio
import logging
import os
import re
import socket
import subprocess
import sys
import threading
import time
from contextlib import closing
from pathlib import Path

import httpx
import pytest
from conftest import wait_for
from labclient import LabProbe, close_of, open_socket, student, teacher
from websockets.exceptions import ConnectionClosed

from app.web import security
from app.web.security import (
    REFUSAL_MAX_DELAY_S,
    REFUSAL_STEP_S,
    REFUSAL_WINDOW_S,
    REFUSALS_FREE,
    SocketCounter,
)
from app.web.settings import Settings, SettingsError

TOKEN = "Vx3-kQ8pL_m2ZtR7wN5cYb4H"
EVIL = "http://evil.example"
KP = "controller.kp_nm_rad"
ROOT = Path(__file__).resolve().parents[3]


@pytest.fixture(scope="module")
def shared_default(server_factory):
    """The quick start: shared mode, loopback trusted (the teacher sits at the host)."""
    return server_factory(token=TOKEN)


@pytest.fixture(scope="module")
def classroom(server_factory):
    return server_factory(mode="per_student", token=TOKEN, trust_loopback=False,
                          max_sessions=30, max_bikes_per_client=30, max_sockets_per_client=40)


def gui_control(probe, label: str) -> dict:
    for m in probe.snapshot():
        if m["type"].startswith("Gui") and str(m.get("props", {}).get("label", "")).startswith(label):
            return m
    raise KeyError(label)


def kp_of(srv, session_id: str = "main") -> float:
    return srv.lab.registry.get(session_id).params.controller.kp_nm_rad


# ---- 1. WebSockets check the Origin -----------------------------------------------------
@pytest.mark.parametrize("path", ["/lab", "/api/telemetry"])
def test_a_foreign_origin_websocket_is_closed_with_1008_and_a_reason(shared_default, path):
    ws = open_socket(shared_default, path, origin=EVIL)
    code, reason = close_of(ws)
    assert code == 1008 and "cross-origin" in reason


def test_a_foreign_page_cannot_drive_the_shared_bike_through_the_relay(shared_default):
    probe = LabProbe(shared_default, "/lab", origin=EVIL)  # the loopback is trusted here
    try:
        wait_for(lambda: probe.ws.close_code is not None, timeout_s=10, what="the relay to close")
        assert probe.ws.close_code == 1008
        assert not any(m["type"].startswith("Gui") for m in probe.snapshot())  # no panel at all
    finally:
        probe.close()


def test_the_origin_check_knows_the_scheme(shared_default):
    https_origin = shared_default.url.replace("http://", "https://")
    code, _ = close_of(open_socket(shared_default, "/api/telemetry", origin=https_origin))
    assert code == 1008
    r = httpx.post(shared_default.url + "/api/push", json={"impulse_ns": 0.0},
                   headers={"Origin": https_origin})
    assert r.status_code == 403
    ok = open_socket(shared_default, "/api/telemetry", origin=shared_default.url)
    assert "t_s" in ok.recv(timeout=5)
    ok.close()


def _try(fn):
    try:
        return fn()
    except KeyError:
        return None


# ---- 2. Host allow-list (DNS rebinding) ----------------------------------------------------
def test_a_forged_host_gets_nothing(shared_default):
    port = shared_default.port
    evil = f"rebind.evil.example:{port}"
    headers = {"Host": evil, "Origin": f"http://{evil}"}
    before = kp_of(shared_default)
    for method, path, body in [("PATCH", "/api/params", {"controller": {"kp_nm_rad": 1.3}}),
                               ("POST", "/api/teacher/lock", {"fields": [KP]}),
                               ("POST", "/api/robot/connect", {"url": "socket://127.0.0.1:9"}),
                               ("GET", "/api/state", None)]:
        r = httpx.request(method, shared_default.url + path, json=body, headers=headers)
        assert r.status_code == 400 and "host" in r.json()["detail"], path
    assert kp_of(shared_default) == before and not shared_default.lab.registry.locked
    code, reason = close_of(open_socket(shared_default, "/lab", host=evil))
    assert code == 1008 and "host" in reason


def test_localhost_names_addresses_and_listed_names_are_allowed(server_factory):
    srv = server_factory(token=TOKEN, allowed_hosts="bikelab.school.test")
    for host in (f"127.0.0.1:{srv.port}", f"localhost:{srv.port}", f"bikelab.school.test:{srv.port}",
                 "BikeLab.School.Test"):
        assert httpx.get(srv.url + "/api/state", headers={"Host": host}).status_code == 200, host
    assert httpx.get(srv.url + "/api/state", headers={"Host": "other.school.test"}).status_code == 400


# ---- 3. Nobody fills the lab without a browser that keeps the cookie -----------------------
def test_requests_without_the_cookie_create_no_bike(classroom):
    registry = classroom.lab.registry
    n = len(registry)
    for _ in range(40):  # cookie-less loads of the lab page, as a cross-site <img> does
        assert httpx.get(classroom.url + "/lab/").status_code == 200
    assert httpx.post(classroom.url + "/api/push", json={"impulse_ns": "x"}).status_code == 422
    httpx.get(classroom.url + "/lab/?session=nope")
    for path in ("/api/telemetry", "/lab"):
        ws = open_socket(classroom, path)
        if path == "/lab":
            code, reason = close_of(ws)
            assert code == 1008 and "seat" in reason
        else:
            ws.recv(timeout=5)
            ws.close()
    assert len(registry) == n


def test_bikes_are_capped_per_address_and_the_cap_counts_students(server_factory):
    srv = server_factory(mode="per_student", token=TOKEN, trust_loopback=False,
                         max_sessions=5, max_bikes_per_client=2)
    a, b = student(srv), student(srv)
    third = httpx.Client(base_url=srv.url, timeout=10)  # the same address
    page = third.get("/lab/")
    assert page.status_code == 503 and "address" in page.text
    code, reason = close_of(open_socket(srv, "/lab", third))
    assert code == 1013 and "address" in reason
    # A cap of 5 means five students (the shared bike is not one of them).
    srv.lab.seats.max_per_address = 10
    others = [student(srv) for _ in range(3)]
    assert srv.lab.seats.count() == 5
    late = httpx.Client(base_url=srv.url, timeout=10)
    assert late.get("/lab/").status_code == 503
    for c in (a, b, third, late, *others):
        c.close()


# ---- 4. A student's bike and cookie live while they use them ------------------------------
def test_the_seat_cookie_is_renewed_and_an_active_bike_outlives_the_idle_timeout(server_factory):
    srv = server_factory(mode="per_student", token=TOKEN, trust_loopback=False, idle_timeout_s=10)
    active, idle = student(srv), student(srv)
    active_id = active.get("/api/state").json()["session_id"]
    idle_id = idle.get("/api/state").json()["session_id"]
    r = active.get("/api/state")
    assert re.search(r"bikelab_seat=[^;]+;.*Max-Age=\d{4,}", r.headers["set-cookie"])
    t_end = time.monotonic() + 14
    while time.monotonic() < t_end:
        assert active.get("/api/state").json()["session_id"] == active_id
        time.sleep(1.0)
    ids = {s.id for s in srv.lab.registry.all()}
    assert active_id in ids and idle_id not in ids


# ---- 5. The public id grants nothing; the projector is read-only --------------------------
def test_the_public_id_is_not_the_key(classroom):
    a = student(classroom)
    secret = a.cookies.get("bikelab_seat")
    public = a.get("/api/state").json()["session_id"]
    assert len(secret) >= 22 and secret != public and public not in secret  # ≥ 128 bits
    kp = kp_of(classroom, public)
    with httpx.Client(base_url=classroom.url, timeout=10, cookies={"bikelab_seat": public}) as thief:
        r = thief.patch("/api/params", json={"controller": {"kp_nm_rad": 0.7}})
        assert r.status_code == 403
    with closing(teacher(classroom, TOKEN)) as t:
        rows = t.get("/api/teacher/sessions").json()
        assert all(secret not in str(row) for row in rows)
    assert kp_of(classroom, public) == kp
    a.close()


def test_the_projector_view_is_read_only_unless_the_teacher_is_signed_in(classroom):
    a = student(classroom)
    public = a.get("/api/state").json()["session_id"]
    kp = kp_of(classroom, public)
    other = student(classroom)
    probe = LabProbe(classroom, f"/lab?session={public}", other)
    try:
        ctl = probe.wait_for(lambda _: _try(lambda: gui_control(probe, "Lean gain Kp")))
        probe.set_value(ctl["uuid"], round(kp + 0.4, 2))
        time.sleep(0.5)
        assert kp_of(classroom, public) == kp
    finally:
        probe.close()
    with closing(teacher(classroom, TOKEN)) as t:
        probe = LabProbe(classroom, f"/lab?session={public}", t)
        try:
            ctl = probe.wait_for(lambda _: _try(lambda: gui_control(probe, "Lean gain Kp")))
            probe.set_value(ctl["uuid"], round(kp + 0.4, 2))
            assert wait_for(lambda: kp_of(classroom, public) == round(kp + 0.4, 2))
        finally:
            probe.close()
    a.close()
    other.close()


# ---- 6. The Docker image does not trust loopback -------------------------------------------
def test_the_docker_image_sets_loopback_untrusted_and_that_makes_loopback_a_student(server_factory):
    dockerfile = (ROOT / "Dockerfile").read_text()
    assert re.search(r"BIKELAB_TRUST_LOOPBACK=false", dockerfile)
    old = os.environ.get("BIKELAB_TRUST_LOOPBACK")
    os.environ["BIKELAB_TRUST_LOOPBACK"] = "false"
    try:
        assert Settings().trust_loopback is False
    finally:
        if old is None:
            os.environ.pop("BIKELAB_TRUST_LOOPBACK")
        else:
            os.environ["BIKELAB_TRUST_LOOPBACK"] = old
    srv = server_factory(token=TOKEN, trust_loopback=False)  # as the image runs
    r = httpx.patch(srv.url + "/api/params", json={"controller": {"kp_nm_rad": 1.0}})
    assert r.status_code == 403
    assert httpx.get(srv.url + "/api/teacher/sessions").status_code == 401


def streaming_socket(srv, path: str):
    """A socket at ``path`` that streams, or None if the server closed it."""
    ws = open_socket(srv, path)
    try:
        ws.recv(timeout=5)
        return ws
    except ConnectionClosed:
        return None


# ---- 7. Sockets per client ------------------------------------------------------------------
def test_sockets_are_capped_per_client_address(server_factory):
    srv = server_factory(token=TOKEN, max_sockets_per_client=5)
    socks = [open_socket(srv, "/api/telemetry?hz=1") for _ in range(5)]
    for s in socks:
        s.recv(timeout=5)
    code, reason = close_of(open_socket(srv, "/api/telemetry?hz=1"))
    assert code == 1013 and "too many" in reason
    socks.pop().close()

    again = wait_for(lambda: streaming_socket(srv, "/api/telemetry?hz=1"), timeout_s=5,
                     what="a socket freed by closing one", every_s=0.3)
    for s in (*socks, again):
        s.close()


def test_an_address_telemetry_is_budgeted(server_factory):
    srv = server_factory(token=TOKEN, telemetry_hz_per_client=30)
    first = open_socket(srv, "/api/telemetry?hz=20")
    first.recv(timeout=5)
    code, reason = close_of(open_socket(srv, "/api/telemetry?hz=15"))
    assert code == 1013 and "already streams 20 Hz" in reason and "at most 30" in reason
    second = open_socket(srv, "/api/telemetry?hz=10")  # what is left
    second.recv(timeout=5)
    first.close()

    third = wait_for(lambda: streaming_socket(srv, "/api/telemetry?hz=15"), timeout_s=10,
                     what="the budget freed by closing a socket", every_s=0.3)
    for ws in (second, third):
        ws.close()


def test_by_default_an_address_streams_one_socket_at_the_top_rate(server_factory):
    srv = server_factory(token=TOKEN)
    top = open_socket(srv, "/api/telemetry?hz=60")
    top.recv(timeout=5)
    code, reason = close_of(open_socket(srv, "/api/telemetry?hz=1"))
    assert code == 1013 and "already streams 60 Hz" in reason and "at most 60" in reason
    top.close()


def freeze_the_refusal_window(srv) -> None:
    """The server's refusal counter on a clock that stands still: however slow the machine,
    the refusals a test makes all fall in one window, so their count alone decides."""
    srv.lab.sockets.clock = lambda: 0.0


def test_a_client_that_leaves_during_a_held_refusal_costs_no_traceback(server_factory, caplog,
                                                                        capfd):
    caplog.set_level(logging.WARNING)
    srv = server_factory(token=TOKEN, telemetry_hz_per_client=10)
    freeze_the_refusal_window(srv)
    for _ in range(REFUSALS_FREE):  # the free ones, answered at once
        close_of(open_socket(srv, "/api/telemetry?hz=20"))
    for path in ("/api/telemetry?hz=20", "/api/telemetry?session=nope", "/api/telemetry?hz=99"):
        open_socket(srv, path).close()  # gone before the held refusal is answered
    wait_for(lambda: srv.lab.sockets.held == 3 and srv.lab.sockets.waiting == 0, timeout_s=30,
             what="the three held refusals to be answered", every_s=0.01)
    out, err = capfd.readouterr()
    assert "Traceback" not in out + err + caplog.text
    assert httpx.get(srv.url + "/api/health", timeout=5).status_code == 200


def test_refusals_from_one_address_are_slowed_after_the_first_few():
    clock = [100.0]
    counter = SocketCounter(1, clock=lambda: clock[0])
    delays = [counter.refusal_delay("10.0.0.7") for _ in range(80)]
    assert delays[:REFUSALS_FREE] == [0.0] * REFUSALS_FREE
    assert delays[REFUSALS_FREE:REFUSALS_FREE + 3] == [0.5, 1.0, 1.5]
    assert max(delays) == REFUSAL_MAX_DELAY_S
    assert counter.refusal_delay("10.0.0.8") == 0.0  # another address is not slowed
    clock[0] += REFUSAL_WINDOW_S + 0.1  # quiet for a window: answered at once again
    assert counter.refusal_delay("10.0.0.7") == 0.0


class FakeTime:
    """A clock that moves only when a held refusal sleeps on it."""

    def __init__(self) -> None:
        self.now = 100.0
        self.slept: list[float] = []

    def clock(self) -> float:
        return self.now

    async def sleep(self, seconds: float) -> None:
        self.slept.append(seconds)
        self.now += seconds


def test_held_refusals_sleep_on_the_schedule_and_a_retrying_loop_gets_under_one_a_second():
    t = FakeTime()
    counter = SocketCounter(1, clock=t.clock, sleep=t.sleep)

    async def refuse(n: int, address: str = "10.0.0.7") -> None:
        for _ in range(n):
            await counter.hold_refusal(address)

    asyncio.run(refuse(REFUSALS_FREE))
    assert t.slept == [] and counter.held == 0  # the first few are answered at once
    asyncio.run(refuse(3))
    assert t.slept == [REFUSAL_STEP_S, 2 * REFUSAL_STEP_S, 3 * REFUSAL_STEP_S]
    assert counter.held == 3 and counter.waiting == 0
    asyncio.run(refuse(1, "10.0.0.8"))
    assert len(t.slept) == 3  # another address is not held
    # A client retrying as soon as it is answered, for a minute: past the first window the
    # holds keep it under one refusal a second, each held at most REFUSAL_MAX_DELAY_S.
    t.now += REFUSAL_WINDOW_S + 0.1
    start, times = t.now, []
    while t.now < start + 60.0:
        times.append(t.now)
        asyncio.run(refuse(1))
    late = [x for x in times if x >= start + REFUSAL_WINDOW_S]
    assert 0 < len(late) < 60.0 - REFUSAL_WINDOW_S
    assert max(t.slept) <= REFUSAL_MAX_DELAY_S


def test_past_the_waiting_cap_and_after_a_client_leaves_refusals_are_not_held(monkeypatch):
    monkeypatch.setattr(security, "REFUSALS_WAITING_MAX", 2)
    gate: list[asyncio.Event] = []

    async def until_released(seconds: float) -> None:
        await gate[0].wait()

    counter = SocketCounter(1, sleep=until_released)

    async def scene() -> None:
        gate.append(asyncio.Event())
        for _ in range(REFUSALS_FREE):
            await counter.hold_refusal("10.0.0.7")
        held = [asyncio.create_task(counter.hold_refusal("10.0.0.7")) for _ in range(2)]
        await asyncio.sleep(0)
        assert counter.waiting == 2
        await asyncio.wait_for(counter.hold_refusal("10.0.0.7"), 5)  # the cap: answered at once
        assert counter.held == 2
        held[0].cancel()  # its client left
        await asyncio.gather(held[0], return_exceptions=True)
        assert counter.waiting == 1
        gate[0].set()
        await held[1]
        assert counter.waiting == 0

    asyncio.run(scene())


def test_a_client_reconnecting_in_a_loop_gets_its_refusals_late(server_factory):
    srv = server_factory(token=TOKEN, max_sockets_per_client=2)
    freeze_the_refusal_window(srv)
    socks = [open_socket(srv, "/api/telemetry?hz=1") for _ in range(2)]
    for s in socks:
        s.recv(timeout=5)
    waits = []
    for i in range(REFUSALS_FREE + 2):
        t0 = time.monotonic()
        code, reason = close_of(open_socket(srv, "/api/telemetry?hz=1"))
        waits.append(time.monotonic() - t0)
        assert code == 1013 and "too many" in reason
        assert srv.lab.sockets.held == max(0, i + 1 - REFUSALS_FREE)  # the first few not held
    # The held ones waited at least as the schedule says (a loaded machine only adds).
    assert waits[REFUSALS_FREE] >= 0.45 and waits[REFUSALS_FREE + 1] >= 0.95
    # The sockets it holds still stream meanwhile.
    assert socks[0].recv(timeout=5)
    for s in socks:
        s.close()


def _evil_patch(srv) -> httpx.Response:
    return httpx.patch(srv.url + "/api/params", json={"controller": {"kp_nm_rad": 1.0}},
                       headers={"Origin": EVIL}, timeout=30)


def test_http_refusals_in_a_loop_are_slowed_too(server_factory):
    srv = server_factory(token=TOKEN)
    freeze_the_refusal_window(srv)
    waits = []
    for i in range(REFUSALS_FREE + 2):
        t0 = time.monotonic()
        r = _evil_patch(srv)
        waits.append(time.monotonic() - t0)
        assert r.status_code == 403 and r.headers["connection"] == "close"
        assert srv.lab.sockets.held == max(0, i + 1 - REFUSALS_FREE)
    assert waits[REFUSALS_FREE] >= 0.45 and waits[REFUSALS_FREE + 1] >= 0.95
    # The same address's good requests are not held: while its next refusal waits (here
    # until the test lets it go), a good request is answered.
    released = threading.Event()

    async def until_released(seconds: float) -> None:
        while not released.is_set():
            await asyncio.sleep(0.01)

    srv.lab.sockets.sleep = until_released
    refused: list[httpx.Response] = []
    waiting = threading.Thread(target=lambda: refused.append(_evil_patch(srv)), daemon=True)
    try:
        waiting.start()
        wait_for(lambda: srv.lab.sockets.waiting == 1, timeout_s=30, what="the refusal to be held")
        assert httpx.get(srv.url + "/api/state", timeout=30).status_code == 200
        assert not refused and srv.lab.sockets.waiting == 1
    finally:
        released.set()
        waiting.join(30)
    assert refused[0].status_code == 403


def test_a_route_refusing_a_relay_in_a_loop_is_slowed_too(server_factory):
    srv = server_factory(mode="per_student", token=TOKEN, trust_loopback=False)
    freeze_the_refusal_window(srv)
    waits = []
    for i in range(REFUSALS_FREE + 1):
        t0 = time.monotonic()
        code, reason = close_of(open_socket(srv, "/lab"))  # no seat cookie
        waits.append(time.monotonic() - t0)
        assert code == 1008 and "seat" in reason
        assert srv.lab.sockets.held == max(0, i + 1 - REFUSALS_FREE)
    assert waits[REFUSALS_FREE] >= 0.45


# ---- 8. Size limits -----------------------------------------------------------------------------
def test_large_bodies_are_refused_unread(shared_default):
    # The headers alone are answered 413: the body, never sent, was never waited for.
    with closing(socket.create_connection(("127.0.0.1", shared_default.port), timeout=30)) as sock:
        sock.sendall(b"PATCH /api/params HTTP/1.1\r\nHost: 127.0.0.1\r\n"
                     b"Content-Type: application/json\r\nContent-Length: 8388608\r\n\r\n")
        assert sock.recv(4096).startswith(b"HTTP/1.1 413")
    big = b'{"controller": {"kp_nm_rad": 1.0, "x": "' + b"a" * (8 * 1024 * 1024) + b'"}}'
    r = httpx.patch(shared_default.url + "/api/params", content=big,
                    headers={"content-type": "application/json"}, timeout=30)
    assert r.status_code == 413

    def chunks():
        for _ in range(20):
            yield b"a" * (128 * 1024)

    r = httpx.post(shared_default.url + "/api/preset", content=chunks(),
                   headers={"content-type": "application/json"}, timeout=30)
    assert r.status_code == 413


def test_websocket_frames_are_limited(shared_default):
    ws = open_socket(shared_default, "/api/telemetry")
    ws.recv(timeout=5)
    ws.send(b"x" * 4096)
    code, _ = close_of(ws)
    assert code == 1009
    relay = open_socket(shared_default, "/lab")
    relay.recv(timeout=10)
    relay.send(b"\x00" * (2 * 1024 * 1024))
    code, _ = close_of(relay)
    assert code in (1003, 1009)


# ---- 9. Token strength by entropy ----------------------------------------------------------------
@pytest.mark.parametrize("token", ["x", "password1234", "aaaaaaaaaaaa", "abcdefghijklmnop",
                                   "changeme-changeme"])
def test_weak_tokens_are_refused_wherever_the_token_is_the_guard(token):
    with pytest.raises(SettingsError, match="weak"):
        Settings(host="0.0.0.0", token=token).checked()
    with pytest.raises(SettingsError, match="weak"):  # the reverse-proxy case
        Settings(host="127.0.0.1", trust_loopback=False, token=token).checked()


def test_a_random_token_passes_and_serve_refuses_a_weak_one_in_one_line():
    Settings(host="0.0.0.0", token=TOKEN).checked()
    env = dict(os.environ, BIKELAB_TOKEN="x", BIKELAB_TRUST_LOOPBACK="false")
    r = subprocess.run([sys.executable, "-m", "app.cli", "serve", "--port", "1"], env=env,
                       capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert r.returncode == 2 and "weak" in r.stderr and "Traceback" not in r.stderr


# ---- 10. viser's own port serves the relay only -------------------------------------------------
@pytest.mark.parametrize("path", ["", "/s/main/op"])
def test_a_direct_connection_to_vipers_port_is_refused(shared_default, path):
    from viser_client import Probe

    before = kp_of(shared_default)
    probe = Probe(f"ws://127.0.0.1:{shared_default.lab.viser_port}{path}")
    try:
        wait_for(lambda: probe.ws.close_code is not None, timeout_s=10, what="viser to close it")
        assert probe.ws.close_code == 1008 and "web server" in probe.ws.close_reason
        for m in probe.snapshot():  # whatever it was shown before the close, it could not act
            if m["type"].startswith("Gui") and "Lean gain Kp" in str(m.get("props", {})):
                with pytest.raises(ConnectionClosed):
                    probe.set_value(m["uuid"], 1.7)
        assert kp_of(shared_default) == before
    finally:
        probe.close()


# ---- 11. Sign-in is rate limited -------------------------------------------------------------------
def test_sign_in_is_rate_limited(server_factory):
    srv = server_factory(mode="per_student", token=TOKEN, trust_loopback=False)
    url = srv.url + "/api/teacher/login"
    codes = [httpx.post(url, json={"token": f"guess-{i}"}).status_code for i in range(8)]
    assert codes[:5] == [403] * 5 and set(codes[5:]) == {429}
    r = httpx.post(url, json={"token": TOKEN})
    assert r.status_code == 429 and int(r.headers["retry-after"]) > 0


# ---- 12. Strict types -----------------------------------------------------------------------------
@pytest.mark.parametrize(("path", "body"), [
    ("/api/push", {"impulse_ns": True}),
    ("/api/push", {"impulse_ns": "0.1"}),
    ("/api/params", {"controller": {"kp_nm_rad": "1.5"}}),
    ("/api/params", {"controller": {"kp_nm_rad": True}}),
    ("/api/speed", {"speed": "1"}),
    ("/api/step", {"periods": 2.5}),  # 2.0 is an integer, as JSON Schema has it
])
def test_bodies_are_strictly_typed(shared_default, path, body):
    with httpx.Client(base_url=shared_default.url, timeout=10) as c:
        before = c.get("/api/params").json()
        method = "PATCH" if path == "/api/params" else "POST"
        r = c.request(method, path, json=body)
        assert r.status_code == 422, r.text
        assert c.get("/api/params").json() == before
        assert c.get("/api/state").json()["push_force_n"] == 0.0


# ---- 13. A reaped bike's telemetry socket is told -------------------------------------------------
def test_a_reaped_bikes_telemetry_socket_is_closed_with_a_reason(classroom):
    a = student(classroom)
    sid = a.get("/api/state").json()["session_id"]
    ws = open_socket(classroom, "/api/telemetry?hz=10", a)
    assert sid in ws.recv(timeout=5)
    classroom.lab.registry.remove(sid)
    code, reason = close_of(ws, timeout=5)
    assert code == 4404 and "reload" in reason
    a.close()


# ---- 14. The robot is the teacher's unless the teacher opens it ----------------------------------
def test_students_read_the_robot_only_if_the_teacher_allows(classroom):
    from app.robot.fakebot import FakeBot

    a = student(classroom)
    with FakeBot(transport="tcp", boot_s=0.1) as bot, closing(teacher(classroom, TOKEN)) as t:
        for _ in range(3):  # a loaded machine can miss the link's 3 s for READY: try again
            r = t.post("/api/robot/connect", json={"url": bot.url, "mode": "tune"})
            if r.status_code != 502:
                break
        assert r.status_code == 200, r.text
        try:
            robot_id = classroom.lab.robot.id
            assert a.get("/api/robot").status_code == 401
            assert a.get("/api/state", params={"session": robot_id}).status_code == 403
            assert t.get("/api/state", params={"session": robot_id}).json()["session_id"] == robot_id
            with httpx.Client(base_url=classroom.url, cookies={"bikelab_seat": robot_id}) as c:
                assert c.get("/api/state").json()["session_id"] != robot_id
            code, reason = close_of(open_socket(classroom, f"/api/telemetry?session={robot_id}", a))
            assert code == 1008 and "teacher" in reason
            code, _ = close_of(open_socket(classroom, f"/lab?session={robot_id}", a))
            assert code == 1008
            assert t.post("/api/teacher/robot-access",
                          json={"students_may_watch": True}).status_code == 200
            assert a.get("/api/robot").status_code == 200
            assert a.get("/api/state", params={"session": robot_id}).status_code == 200
            ws = open_socket(classroom, f"/api/telemetry?session={robot_id}", a)
            assert robot_id in ws.recv(timeout=5)
            ws.close()
        finally:
            t.post("/api/teacher/robot-access", json={"students_may_watch": False})
            t.post("/api/robot/disconnect")
    a.close()


# ---- 15. Refusals are documented close codes, a garbage frame one log line, pages unframed --------
def test_garbage_frames_through_the_relay_close_with_1003_and_one_line_of_log(shared_default,
                                                                             caplog, capfd):
    caplog.set_level(logging.WARNING)
    relay = open_socket(shared_default, "/lab")
    relay.recv(timeout=10)
    relay.send(b"\xc1garbage")
    code, _ = close_of(relay)
    assert code == 1003
    time.sleep(0.3)
    out, err = capfd.readouterr()
    assert "Traceback" not in out + err + caplog.text
    assert sum("bad frame" in r.getMessage() for r in caplog.records) == 1


def test_pages_may_not_be_framed(shared_default):
    for path in ("/", "/teacher", "/lab/", "/api/state", "/docs"):
        r = httpx.get(shared_default.url + path)
        assert r.headers["x-frame-options"] == "DENY", path
        assert "frame-ancestors 'none'" in r.headers["content-security-policy"], path
        assert r.headers["x-content-type-options"] == "nosniff"


def test_the_teacher_cookie_is_signed_expires_and_signs_out(classroom):
    with httpx.Client(base_url=classroom.url, timeout=10) as c:
        r = c.post("/api/teacher/login", json={"token": TOKEN})
        assert r.status_code == 204
        set_cookie = r.headers["set-cookie"]
        assert "Max-Age=" in set_cookie and "HttpOnly" in set_cookie and TOKEN not in set_cookie
        value = c.cookies.get("bikelab_teacher")
        assert c.get("/api/teacher/sessions").status_code == 200
        assert c.post("/api/teacher/logout").status_code == 204
    with httpx.Client(base_url=classroom.url, timeout=10,
                      cookies={"bikelab_teacher": value}) as replay:
        assert replay.get("/api/teacher/sessions").status_code == 403
    forged = value.rsplit(".", 1)[0] + ".AAAA"
    with httpx.Client(base_url=classroom.url, timeout=10, cookies={"bikelab_teacher": forged}) as f:
        assert f.get("/api/teacher/sessions").status_code == 403


def test_an_old_raw_token_cookie_is_not_a_credential(classroom):
    with httpx.Client(base_url=classroom.url, timeout=10, cookies={"bikelab_token": TOKEN}) as c:
        assert c.get("/api/teacher/sessions").status_code == 401


def test_a_websocket_refused_for_a_full_lab_says_so(server_factory):
    srv = server_factory(mode="per_student", token=TOKEN, trust_loopback=False, max_sessions=1)
    first = student(srv)
    late = httpx.Client(base_url=srv.url, timeout=10)
    late.get("/lab/")
    code, reason = close_of(open_socket(srv, "/lab", late))
    assert code == 1013 and "full" in reason
    first.close()
    late.close()



def test_state_of_another_bike_by_public_id_is_read_only_and_the_robot_stays_hidden(classroom):
    a, b = student(classroom), student(classroom)
    ida = a.get("/api/state").json()["session_id"]
    assert b.get("/api/state", params={"session": ida}).json()["session_id"] == ida
    assert b.get("/api/state", params={"session": "nope"}).status_code == 404
    assert b.get("/api/state", params={"session": "robot"}).status_code == 404  # none connected
    a.close()
    b.close()
