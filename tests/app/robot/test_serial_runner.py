"""The dashboard's side of the serial robot, against fakebot on real pseudo-terminals and
TCP sockets and a real server: write semantics, link loss and reconnection, passthrough
balancing in real time, gains as a file, and who may touch the port."""

from __future__ import annotations

import os
import subprocess
import sys
import time

import httpx
import pytest
from conftest import wait_for

from app.core.params import ParamError
from app.robot import protocol as proto
from app.robot.fakebot import FakeBot
from app.robot.link import RobotWriteError
from app.robot.runner import ROBOT_ID

KP = "controller.kp_nm_rad"
TOKEN = "robot-token-0123456789"


@pytest.fixture
def robot_server(live_server):
    """The module's server, with its robot disconnected again after each test."""
    yield live_server
    live_server.lab.robot.disconnect()


def connect(srv, url, mode="tune"):
    r = httpx.post(f"{srv.url}/api/robot/connect", json={"url": url, "mode": mode}, timeout=15)
    assert r.status_code == 200, r.text
    return r.json()


def status(srv):
    return httpx.get(f"{srv.url}/api/robot", timeout=5).json()


def test_write_shows_the_echoed_value_and_a_nak_changes_nothing(robot_server):
    srv = robot_server
    with FakeBot(transport="pty", boot_s=0.1) as bot:
        st = connect(srv, bot.url)
        assert st["connected"] and st["mode"] == "tune" and st["schema_matches"]
        assert st["status"] == f"connected (tune) to {bot.url}"
        robot = srv.lab.robot.session  # the lab's Session over the serial runner
        assert srv.lab.registry.get(ROBOT_ID) is robot  # /lab/?session=robot finds it

        r = httpx.post(f"{srv.url}/api/robot/set", json={"name": KP, "value": 3.123456789})
        assert r.status_code == 200, r.text
        echoed = r.json()["value"]
        assert echoed == "3.12346" == bot.robot._wire_value(bot.robot.index[KP])
        assert status(srv)["values"][KP]["value"] == echoed
        assert robot.params.controller.kp_nm_rad == float(echoed)

        version = robot.params_version
        r = httpx.post(f"{srv.url}/api/robot/set", json={"name": KP, "value": 11})
        assert r.status_code == 422
        d = r.json()["detail"][0]
        assert (d["reason"], d["lo"], d["hi"], d["unit"], d["value"]) == (
            "range", "0", "10", "N·m/rad", echoed)
        assert "0 to 10" in d["msg"]
        assert status(srv)["values"][KP]["value"] == echoed
        assert robot.params.controller.kp_nm_rad == float(echoed)
        assert robot.params_version == version

        r = httpx.post(f"{srv.url}/api/robot/set",
                       json={"name": "safety.tilt_cutoff_deg", "value": 1.5})
        assert r.status_code == 422 and r.json()["detail"][0]["reason"] == "conflict"
        r = httpx.post(f"{srv.url}/api/robot/set", json={"name": "no.such", "value": 1})
        assert r.status_code == 422 and r.json()["detail"][0]["reason"] == "unknown"

        # The panel's path: update_params, refused with a message, nothing changed.
        with pytest.raises(ParamError):  # the schema's bounds: nothing is sent
            robot.update_params({"controller": {"kp_nm_rad": 11.0}})
        with pytest.raises(RobotWriteError, match="pid_wheel"):  # the firmware has no LQR
            robot.update_params({"controller": {"kind": "lqr"}})
        with pytest.raises(ValueError, match=r"does not hold bike\.frame_mass_kg"):
            robot.update_params({"bike": {"frame_mass_kg": 0.5}})
        with pytest.raises(ValueError, match="cannot be pushed"):
            robot.push(0.03)
        assert robot.params.controller.kind == bot.robot.values["controller.kind"]
        assert bot.robot.values[KP] == proto.quantize(float(echoed))
        robot.update_params({"controller": {"kp_nm_rad": 2.5}})
        assert bot.robot.values[KP] == 2.5 and robot.params.controller.kp_nm_rad == 2.5

        # The robot's telemetry drives the same state every display reads.
        assert wait_for(lambda: robot.state().t_s > 0.5)
        r = httpx.get(f"{srv.url}/api/state", params={"session": ROBOT_ID})
        assert r.json()["session_id"] == ROBOT_ID and "real robot" in r.json()["status"]
        assert len(robot.history(5.0)) > 10

        r = httpx.post(f"{srv.url}/api/robot/connect", json={"url": bot.url})
        assert r.status_code == 409  # one robot at a time: the link stays up
        assert status(srv)["connected"]


def test_gains_export_and_restore(robot_server):
    srv = robot_server
    with FakeBot(transport="tcp", boot_s=0.1) as bot:
        connect(srv, bot.url)
        text = httpx.get(f"{srv.url}/api/robot/gains.txt").text
        assert f"{KP} = {status(srv)['values'][KP]['value']}  # 0 to 10 N·m/rad" in text
        before = bot.robot.values[KP]
        httpx.post(f"{srv.url}/api/robot/set", json={"name": KP, "value": 4.5})
        httpx.post(f"{srv.url}/api/robot/set", json={"name": "safety.rearm_deg", "value": 5})
        assert bot.robot.values[KP] == 4.5

        bad = text.replace(f"{KP} = ", f"{KP} = 99 #")
        r = httpx.post(f"{srv.url}/api/robot/gains", content=bad,
                       headers={"content-type": "text/plain"})
        assert r.status_code == 422 and "outside 0 to 10" in r.text
        assert bot.robot.values[KP] == 4.5  # a bad line: nothing written

        r = httpx.post(f"{srv.url}/api/robot/gains", content=text,
                       headers={"content-type": "text/plain"})
        assert r.status_code == 200, r.text
        assert set(r.json()["written"]) == {KP, "safety.rearm_deg"}
        assert bot.robot.values[KP] == proto.quantize(before)
        assert httpx.post(f"{srv.url}/api/robot/save").json() == {"saved": True}


def test_link_loss_is_shown_and_the_link_comes_back(robot_server):
    srv = robot_server
    bot = FakeBot(transport="tcp", boot_s=0.1).start()
    port = bot.link.port
    try:
        connect(srv, bot.url)
        robot = srv.lab.robot.session
        assert wait_for(lambda: robot.state().t_s > 0.3)
        bot.stop()  # the emulator vanishes mid-stream
        t_main = srv.session.state().t_s
        assert wait_for(lambda: status(srv)["link"] == "lost", timeout_s=6)
        st = status(srv)
        assert st["status"].startswith("link lost, retrying") and not st["connected"]
        assert "link lost" in robot.state().status
        time.sleep(1.5)  # still lost, still retrying; the simulated bike runs on
        assert status(srv)["link"] == "lost"
        assert srv.session.state().t_s > t_main + 1.0

        bot = FakeBot(transport="tcp", port=port, boot_s=0.1).start()  # it comes back
        assert wait_for(lambda: status(srv)["connected"], timeout_s=8)
        st = status(srv)
        assert st["reconnects"] >= 1 and st["link_losses"] >= 1 and st["mode"] == "tune", st
        assert st["events"][-1].endswith(f"connected (tune) to {bot.url}")
        t0 = robot.state().t_s
        assert wait_for(lambda: robot.state().t_s > t0 + 0.3)  # telemetry flows again
    finally:
        bot.stop()


@pytest.fixture
def fakebot_process():
    """``python -m app.robot.fakebot`` on a pseudo-terminal, in a process (and GIL) of its own."""
    env = {**os.environ, "PYTHONPATH": os.getcwd()}
    proc = subprocess.Popen([sys.executable, "-m", "app.robot.fakebot", "--boot-s", "0.1",
                             "--lean", "1"], stdout=subprocess.PIPE, text=True, env=env)
    try:
        line = proc.stdout.readline()
        assert line.startswith("fakebot: serving on /dev/"), line
        yield line.split()[-1]
    finally:
        proc.terminate()
        proc.wait(10)


def _raw_sent_and_taken(robot) -> tuple[int, int]:
    """The robot's loop counter in its newest RAW frame (one frame a loop), and how many
    RAW frames the server has taken."""
    with robot.lock:
        return robot._raw.cycle, robot.passthrough_stats()["raw_frames"]


def test_passthrough_balances_the_robot_over_a_pty(robot_server, fakebot_process):
    srv = robot_server
    st = connect(srv, fakebot_process, mode="pass")
    assert st["mode"] == "pass"
    robot = srv.lab.robot
    assert robot.client.heartbeat()["mode"] == "pass"
    wait_for(lambda: robot._raw is not None, 10, "the first RAW frame")
    cycle0, taken0 = _raw_sent_and_taken(robot)
    leans = []
    t0 = time.monotonic()
    while time.monotonic() < t0 + 6.0:
        leans.append(robot.session.state().lean_est_deg)
        time.sleep(0.05)
    cycle1, taken1 = _raw_sent_and_taken(robot)
    p = status(srv)["passthrough"]
    counters = robot.client.counters()  # the robot's own: watchdog trips, tilt cutoffs
    assert counters["wdt"] == 0 and p["watchdog_trips"] == 0, (counters, p)
    assert counters["cut"] == 0  # never tilted past the cutoff: it stayed up
    assert max(abs(x) for x in leans[40:]) < 3.0  # upright after the first 2 s
    sent = (cycle1 - cycle0) & 0xFFFF  # the robot's loops meanwhile: one RAW frame each
    assert sent > 0 and taken1 - taken0 >= 0.95 * sent, (sent, taken1 - taken0)  # reached us
    assert p["commands"] >= p["raw_frames"] - 2  # and (nearly) every one was answered
    # The frame-to-command time is reported (how short it is under load: benchmarks/); the
    # robot's own watchdog, which trips on late commands, is the test of keeping up.
    assert p["cycle_ms_median"] > 0.0
    # The estimator and controller are the server's: any of the lab's runs here.
    robot.session.update_params({"controller": {"kind": "lqr"}, "estimator": {"kind": "dcm"}})
    assert robot.params.controller.kind == "lqr"
    assert robot.client.values["controller.kind"].text != "lqr"
    time.sleep(2.0)
    counters = robot.client.counters()
    assert counters["wdt"] == 0 and counters["cut"] == 0, counters
    assert abs(robot.session.state().lean_est_deg) < 3.0

    r = httpx.post(f"{srv.url}/api/robot/mode", json={"mode": "tune"})
    assert r.status_code == 200 and robot.client.heartbeat()["mode"] == "tune"
    assert robot.params.controller.kind == robot.client.values["controller.kind"].text
    r = httpx.post(f"{srv.url}/api/robot/mode", json={"mode": "fly"})
    assert r.status_code == 422


def test_bad_urls_get_a_clear_answer(robot_server):
    srv = robot_server
    for url, code in (("http://example.com", 422), ("socket://127.0.0.1:99999", 422),
                      ("rm -rf /", 422), ("/dev/no-such-robot", 502),
                      ("socket://127.0.0.1:1", 502)):
        r = httpx.post(f"{srv.url}/api/robot/connect", json={"url": url}, timeout=10)
        assert r.status_code == code, (url, r.text)
        assert "Traceback" not in r.text and r.json()["detail"][0]["msg"]
    assert status(srv)["link"] == "disconnected"
    r = httpx.post(f"{srv.url}/api/robot/set", json={"name": KP, "value": 1})
    assert r.status_code == 409 and "no robot" in r.text
    assert isinstance(httpx.get(f"{srv.url}/api/robot/ports").json(), list)


def test_the_serial_port_is_the_operators(server_factory):
    srv = server_factory(trust_loopback=False, token=TOKEN)
    routes = [("post", "/api/robot/connect", {"url": "socket://127.0.0.1:1"}),
              ("get", "/api/robot", None), ("get", "/api/robot/ports", None),
              ("post", "/api/robot/set", {"name": KP, "value": 1}),
              ("post", "/api/robot/mode", {"mode": "pass"}), ("post", "/api/robot/save", None),
              ("post", "/api/robot/disconnect", None), ("get", "/api/robot/gains.txt", None)]
    for method, path, body in routes:
        kw = {"json": body} if body is not None else {}
        assert httpx.request(method, srv.url + path, **kw).status_code == 401, path
        wrong = {"Authorization": "Bearer not-the-token"}
        assert httpx.request(method, srv.url + path, headers=wrong, **kw).status_code == 403
    r = httpx.post(f"{srv.url}/api/robot/connect", json={"url": "http://x"},
                   headers={"Authorization": f"Bearer {TOKEN}"})
    assert r.status_code == 422
    # A student who names the robot's session id cannot change it either.
    from app.web.access import Caller, Policy, Role, SessionView

    student = SessionView(srv.lab.robot.session, Caller(Role.STUDENT, owns="x"), Policy)
    with pytest.raises(ValueError, match="teacher"):
        student.update_params({"controller": {"kp_nm_rad": 3.0}})


def test_the_lab_mirrors_the_robot_and_its_panel_writes_through_ack(robot_server):
    from viser_client import Probe

    srv = robot_server
    with FakeBot(transport="pty", boot_s=0.1) as bot:
        connect(srv, bot.url)
        probe = Probe(f"ws://127.0.0.1:{srv.port}/lab?session={ROBOT_ID}")
        try:
            kp = probe.wait_for(lambda _: _try(lambda: probe.gui("Lean gain Kp")))
            probe.wait_for(lambda _: any("connected (tune)" in c
                                         for c in probe.markdown_contents()), timeout=5)
            probe.set_value(kp["uuid"], 3.3)  # a slider: a SET, applied with its ACK
            assert wait_for(lambda: bot.robot.values[KP] == proto.quantize(3.3))
            assert wait_for(lambda: srv.lab.robot.params.controller.kp_nm_rad == 3.3)
            kind = probe.gui("Controller", "GuiDropdownMessage")
            probe.set_value(kind["uuid"], "lqr")  # the firmware has no LQR: a NAK
            probe.wait_for(lambda _: any("Not applied" in c and "refused" in c
                                         for c in probe.markdown_contents()), timeout=5)
            assert bot.robot.values["controller.kind"] == "pid_wheel"
            probe.wait_for(lambda _: any("real robot" in c or "BALANCING" in c
                                         for c in probe.markdown_contents()), timeout=5)
        finally:
            probe.close()


def _try(fn):
    try:
        return fn()
    except KeyError:
        return None


def test_the_robots_loop_and_its_warnings_reach_the_status(robot_server):
    """HB's loop rate, overruns and late count are in the status; EVT LATE and WDT are in
    the link's history before the robot disarms, and passthrough is taken up again."""
    srv = robot_server
    with FakeBot(transport="tcp", boot_s=0.1) as bot:
        connect(srv, bot.url, mode="pass")
        assert wait_for(lambda: status(srv)["robot_loop"].get("hz", 0) > 0, timeout_s=10)
        loop = status(srv)["robot_loop"]
        assert {"hz", "over", "late", "dirty"} <= set(loop)
        assert "robot loop" in status(srv)["loop_text"]  # the panel's line
        # The host stalls: the robot warns, holds, disarms; the runner takes up passthrough.
        # The host's next command would end a one-off stall before the robot's next period
        # saw it, so the silence is held until the robot has disarmed.
        deadline = time.monotonic() + 10.0
        while bot.robot.mode != "stop" and time.monotonic() < deadline:
            bot.robot.last_host_s = time.monotonic() - 10.0
            time.sleep(0.0005)
        assert bot.robot.mode == "stop", "the robot never disarmed in a held silence"
        assert wait_for(lambda: any("over half its watchdog" in e for e in status(srv)["events"]),
                        timeout_s=10)
        assert wait_for(lambda: any("DISARM" in e for e in status(srv)["events"]), timeout_s=10)
        assert "last warning:" in status(srv)["loop_text"]
        assert wait_for(lambda: bot.robot.mode == "pass", timeout_s=10)


def test_a_robot_s_row_is_what_it_knows_and_nan_or_0_for_the_rest():
    from app.core.row import FIELDS, INTEGRAL, Row

    row = Row.unknown(t_s=1.5, lean_est_deg=2.0, pwm_duty=40, armed=1)
    for name, integral in zip(FIELDS, INTEGRAL, strict=True):
        value = getattr(row, name)
        if name in ("t_s", "lean_est_deg", "pwm_duty", "armed"):
            assert value == {"t_s": 1.5, "lean_est_deg": 2.0, "pwm_duty": 40, "armed": 1}[name]
        elif integral:
            assert value == 0, name  # a flag nobody raised, a pin nobody drove
        else:
            assert value != value, name  # NaN: not known
    with pytest.raises(TypeError, match="not a Row field: lean"):
        Row.unknown(lean=1.0)


@pytest.mark.parametrize("flags,armed,watchdog", [(0, False, False), (1, True, False),
                                                  (2, False, True), (3, True, True)])
def test_a_raw_frame_names_its_flag_bits(flags, armed, watchdog):
    frame = proto.RawFrame(1, (0, 0, 0), (0, 0, 0), (0, 0, 0), 0, 0, 0, 0, flags)
    assert (frame.armed, frame.watchdog) == (armed, watchdog)
