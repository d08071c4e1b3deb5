"""The bikes' worker process: real time, isolation, and a worker that never outlives its
server. What every runner does alike is in test_runners.py."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
import time

import httpx
from conftest import wait_for

from app.runtime.session import Session
from app.runtime.worker import Worker


def test_state_advances_never_ahead_of_real_time(worker):
    s = Session(worker.runner(seed=11), session_id="rt")
    assert wait_for(lambda: s.state().t_s > 0.2)
    t0, w0 = s.state().t_s, time.monotonic()
    time.sleep(1.0)
    factor = (s.state().t_s - t0) / (time.monotonic() - w0)
    # Simulated time advances and never runs ahead of the wall clock (the margin: rows read
    # a batch late; a busy machine only slows it: how near real time it keeps is
    # measured in benchmarks/).
    assert 0.0 < factor < 1.25
    st = s.state()
    assert st.session_id == "rt" and st.status.startswith("balancing") and not st.fallen
    assert 0 < worker.stats().achieved_hz <= 1.05 * 200 and worker.stats().ticks > 0


def test_sessions_are_isolated(worker):
    a = Session(worker.runner(seed=16), session_id="iso-a")
    b = Session(worker.runner(seed=17), session_id="iso-b")
    assert wait_for(lambda: a.state().t_s > 0.3 and b.state().t_s > 0.3)
    a.pause()
    a.update_params({"controller": {"kp_nm_rad": 3.1}})
    tb = b.state().t_s
    assert wait_for(lambda: b.state().t_s > tb + 0.2)
    assert not b.state().paused and b.params_version == 0 and b.params.controller.kp_nm_rad != 3.1
    a.resume()
    a.close()
    assert wait_for(lambda: b.state().t_s > tb + 0.4)


def test_worker_exits_on_stop():
    w = Worker()
    Session(w.runner(seed=1))
    pid = w.pid
    assert w.running
    w.stop()
    assert not w.running and not _alive(pid)


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(")")[-1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def test_worker_exits_when_the_server_is_killed(tmp_path):
    script = textwrap.dedent("""
        import sys, time
        from app.runtime.session import Session
        from app.runtime.worker import Worker
        w = Worker()
        Session(w.runner(seed=1))
        print(w.pid, flush=True)
        time.sleep(60)
    """)
    parent = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    try:
        pid = int(parent.stdout.readline())
        assert _alive(pid)
        os.kill(parent.pid, 9)
        parent.wait(5)
        assert wait_for(lambda: not _alive(pid), timeout_s=5.0)
    finally:
        parent.kill()
        parent.wait()


def test_per_student_server_with_bikes_in_their_own_process(server_factory):
    srv = server_factory(mode="per_student", sim_process=True)
    assert srv.lab.worker is not None and srv.lab.worker.running
    assert srv.lab.loop is srv.lab.worker  # the loop stepping the bikes is the worker's
    with httpx.Client(base_url=srv.url, timeout=10) as c:
        r = c.get("/lab/")
        assert r.status_code == 200 and "bikelab_seat" in c.cookies  # a seat of its own
        r = c.patch("/api/params", json={"controller": {"kp_nm_rad": 3.2}})
        assert r.status_code == 200
        assert wait_for(lambda: c.get("/api/state").json()["t_s"] > 0.3)
        state = c.get("/api/state").json()
        assert state["session_id"] != "main" and not state["fallen"]  # its own bike
        assert state["params_version"] == 1
        assert c.patch("/api/params", json={"controller": {"kp_nm_rad": -1}}).status_code == 422
        assert c.post("/api/push", json={"impulse_ns": 0.02}).status_code == 200
        c.post("/api/pause")
        t0 = c.get("/api/state").json()["t_s"]
        r = c.post("/api/step", json={"periods": 5})
        assert abs(r.json()["state"]["t_s"] - t0 - 5 / 200) < 1e-6
        c.post("/api/resume")
        csv = c.get("/api/telemetry.csv", params={"seconds": 1}).text
        assert csv.startswith("t_s,") and len(csv.splitlines()) > 10
        # The worker's loop statistics arrive twice a second.
        assert wait_for(lambda: c.get("/api/health").json()["loop"]["achieved_hz"] > 150)
        assert c.get("/api/health").json()["sessions"] >= 2


def test_a_command_returns_with_the_rows_of_the_tick_that_ran_it(worker):
    from app.core.row import FIELDS

    s = Session(worker.runner(seed=18), session_id="ack")
    assert wait_for(lambda: s.state().t_s > 0.3)
    push = FIELDS.index("push_force_n")
    for _ in range(5):
        before = s.steps
        s.push(0.02)
        # Acknowledged with the batch of the first tick that ran it, whose rows were
        # delivered first: the shove is already in the session's rows.
        rows = s.history(0.1)
        assert s.steps > before and (rows[:, push] > 0.0).any()
        time.sleep(0.3)
    s.close()
