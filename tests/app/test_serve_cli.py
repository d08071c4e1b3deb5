"""`bikelab serve` as a user runs it: one URL printed, up in seconds, Ctrl-C frees the ports."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys

import httpx
from conftest import wait_for

from app.web.lifecycle import free_port


def port_is_free(port: int) -> bool:
    with socket.socket() as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
        return True


def test_serve_prints_one_url_comes_up_and_ctrl_c_stops_everything():
    port, viser_port = free_port(), free_port()
    proc = subprocess.Popen(
        [sys.executable, "-m", "app.cli", "serve", "--port", str(port), "--viser-port", str(viser_port)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        env=dict(os.environ, PYTHONUNBUFFERED="1"))
    try:
        first_line = proc.stdout.readline()
        assert f"http://127.0.0.1:{port}/" in first_line
        def healthy() -> bool:
            try:
                return httpx.get(f"http://127.0.0.1:{port}/api/health", timeout=5).status_code == 200
            except httpx.HTTPError:
                return False

        wait_for(healthy, 120, "the server to answer /api/health")
        assert httpx.get(f"http://127.0.0.1:{port}/lab/", timeout=5).status_code == 200
        assert not port_is_free(port) and not port_is_free(viser_port)
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=15) in (0, 130)  # 130: stopped by Ctrl-C, as shells report it
        assert port_is_free(port), "the HTTP port is still taken after Ctrl-C"
        assert port_is_free(viser_port), "the 3D scene's port is still taken after Ctrl-C"
        assert "Traceback" not in proc.stderr.read()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_serve_refuses_a_taken_port_in_one_line():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        r = subprocess.run([sys.executable, "-m", "app.cli", "serve", "--port", str(port)],
                           capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    assert "cannot listen" in r.stderr and len(r.stderr.strip().splitlines()) == 1


def test_serve_refuses_bad_flags_in_one_line():
    for argv in (["--port", "0"], ["--port", "http"], ["--host", "not-an-address"],
                 ["--mode", "party"], ["--set", "controller.kp_nm_rad=99"]):
        r = subprocess.run([sys.executable, "-m", "app.cli", "serve", *argv],
                           capture_output=True, text=True, timeout=60)
        assert r.returncode == 2, argv
        assert len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr, argv


def test_the_start_message_names_the_mode_the_teacher_page_and_the_sign_in():
    port = free_port()
    env = dict(os.environ, PYTHONUNBUFFERED="1", BIKELAB_TOKEN="Rq4-Zt8wLm2_xKv7NcYb5Hp3")
    proc = subprocess.Popen([sys.executable, "-m", "app.cli", "serve", "--port", str(port),
                             "--mode", "per_student"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env)
    try:
        lines = [proc.stdout.readline() for _ in range(3)]
        text = "".join(lines)
        assert "Mode: per_student" in text
        assert f"http://127.0.0.1:{port}/teacher" in text and "sign in with the token" in text
    finally:
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=15)
    shared = subprocess.Popen([sys.executable, "-m", "app.cli", "serve", "--port", str(port)],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    try:
        text = "".join(shared.stdout.readline() for _ in range(3))
        assert "Mode: shared" in text and "no sign-in needed on this machine" in text
    finally:
        shared.send_signal(signal.SIGINT)
        shared.wait(timeout=15)
