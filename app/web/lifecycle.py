"""The composition root: everything one server runs, built, started and stopped together.

``Lab`` holds the sessions and their loop, viser and the 3D lab on it, the real robot, the
class's rules and seats, and the web layer's guards; a background thread keeps the bikes
in real time first (the governor) and reaps idle bikes.
"""

from __future__ import annotations

import contextlib
import gc
import logging
import os
import secrets
import sys
import threading
import time

import viser

from app.core.params import LabParams
from app.robot.runner import ROBOT_ID, SerialRunner
from app.runtime.lessons import LessonBook
from app.runtime.loop import BikeLoop, RealTimeLoop
from app.runtime.registry import SessionRegistry
from app.runtime.runner import InProcessRunner
from app.runtime.session import Session
from app.runtime.worker import Worker
from app.viewer.governor import CpuIdle
from app.viewer.lab3d import Lab3D
from app.viewer.panel.robot import add_robot_folder
from app.viewer.viser_compat import close_client, request_path
from app.web.access import TEACHER, VIEWER, Caller, ClassRules, Role, SessionView
from app.web.classroom import Classroom
from app.web.seats import Seats
from app.web.security import CLOSE_POLICY, HostRules, SocketCounter
from app.web.settings import Settings
from app.web.signin import SignInLimiter, TeacherSessions

log = logging.getLogger(__name__)
COOKIE_MAX_AGE_S = 12 * 3600  # a seat's cookie, renewed on each use; the bike's life is idle_timeout_s
ROLE_PATHS = {"te": TEACHER, "ro": VIEWER}  # and "st": the student owning the bike


def free_port(host: str = "127.0.0.1") -> int:
    import socket

    with socket.socket() as s:
        s.bind((host, 0))
        return s.getsockname()[1]


class Lab:
    """Everything one server runs: sessions, loop, viser and the 3D lab on it, the guards."""

    def __init__(self, params: LabParams | None = None, settings: Settings | None = None) -> None:
        self.settings = settings or Settings()
        st = self.settings
        # The bikes step in the worker process (a GIL of their own), or in this one. The
        # registry builds each bike's runner there or here, then the Session over it.
        self.worker = Worker() if st.use_worker else None
        runners = self.worker.runner if self.worker is not None else InProcessRunner
        # The registry counts the shared bike too; max_sessions counts students' bikes.
        self.registry = SessionRegistry(params, mode=st.mode, cap=st.max_sessions + 1,
                                        idle_s=st.idle_timeout_s, runner_factory=runners)
        # The loop stepping the bikes: the worker's, over there, or one in this process.
        self.loop: BikeLoop = (self.worker if self.worker is not None
                               else RealTimeLoop(self.registry.all))
        # A real robot on a serial port, if any: its runner, then the Session over it.
        self.robot = SerialRunner(self.registry, robot_hosts=st.robot_host_names)
        self.robot_session = Session(self.robot, session_id=ROBOT_ID)
        self.rules = ClassRules(locked=lambda: self.registry.locked)
        self.seats = Seats(self.registry, max_bikes=st.max_sessions,
                           max_per_address=st.max_bikes_per_client)
        self.classroom = Classroom(self.registry, self.seats)
        # The lessons (every file checked now) and each student's progress through them,
        # one book for the routes and the 3D lab's panel alike.
        self.lessons = LessonBook(robot=self.robot, base=self.registry.base_params)
        self.teacher_sessions = TeacherSessions(st.teacher_session_s)
        self.sign_in_limiter = SignInLimiter()
        self.hosts = HostRules(st.host, st.extra_hosts)
        self.sockets = SocketCounter(st.max_sockets_per_client, st.telemetry_hz_per_client)
        # Only the relay knows this: viser's own port refuses any path without it.
        self.relay_key = secrets.token_urlsafe(24)
        self.viser_port_wanted = st.viser_port
        self.viser: viser.ViserServer | None = None
        self.viser_port = 0
        self.lab3d: Lab3D | None = None
        self.started = time.monotonic()
        self._reaper_stop = threading.Event()
        self._reaper: threading.Thread | None = None

    # ---- lifecycle --------------------------------------------------------------------
    def start(self) -> None:
        # The loop thread must get the GIL back promptly even while viser and the event
        # loop are busy: a shorter switch interval keeps its period error low.
        sys.setswitchinterval(0.001)
        # Keep the server ahead of other programs on the machine (a browser rendering
        # WebGL in software can take both cores): the bikes are the real-time part.
        # Only root may raise priority; elsewhere this quietly does nothing.
        with contextlib.suppress(AttributeError, OSError):
            os.setpriority(os.PRIO_PROCESS, 0, -10)
        port = self.viser_port_wanted or free_port()
        self.viser = viser.ViserServer(host="127.0.0.1", port=port, label="Bike Lab",
                                       verbose=False)
        self.viser_port = self.viser.get_port()
        self.lab3d = Lab3D(self.viser, self.view_for_viser_client, panel_hooks=[
            lambda client, session: add_robot_folder(client, session, self.robot)],
            loop_stats=self.loop.stats, lessons=self.lessons)
        self.lab3d.start()
        self.loop.start()
        self._reaper_stop.clear()
        self._reaper = threading.Thread(target=self._reap, name="bikelab-reaper", daemon=True)
        self._reaper.start()
        # Everything built so far lives as long as the server: keep it out of the garbage
        # collector's full passes, which would otherwise stall the loop for milliseconds.
        gc.freeze()

    def stop(self) -> None:
        self._reaper_stop.set()
        if self._reaper is not None:
            self._reaper.join(5)
        self.loop.stop()
        self.robot.disconnect()
        if self.lab3d is not None:
            self.lab3d.stop()
        if self.viser is not None:
            self.viser.stop()

    def _reap(self) -> None:
        """Once a second: keep the bikes in real time first, reap idle bikes now and then."""
        last_reap = time.monotonic()
        last_overruns = self.loop.overruns
        cpu_idle = CpuIdle()
        while not self._reaper_stop.wait(1.0):
            overruns = self.loop.overruns
            self.govern(overruns - last_overruns, self.loop.stats().busy_fraction, cpu_idle())
            last_overruns = overruns
            try:
                self.classroom.observe()
            except Exception:  # the class table must never stop the governor
                log.exception("class table update failed")
            if time.monotonic() - last_reap > min(30.0, self.settings.idle_timeout_s / 4):
                self.registry.reap()
                last_reap = time.monotonic()

    def govern(self, new_overruns: int, busy_fraction: float,
               cpu_idle: float | None = None) -> None:
        """Under overload, slow the 3D scenes before any bike falls behind real time.

        The rules are ``app.viewer.governor``'s: with the bikes in this process, a loop
        busy most of its period (or busy and overrunning) slows the scenes; with the bikes
        in a process of their own, only a loop losing time on a machine short of CPU
        (``cpu_idle``: the idle fraction over the last second) does.
        """
        if self.lab3d is None:
            return
        self.lab3d.govern(new_overruns, busy_fraction, shared_lock=self.worker is None,
                          cpu_idle=cpu_idle)

    # ---- views --------------------------------------------------------------------------
    def view(self, session, caller: Caller) -> SessionView:
        """``session`` as ``caller`` sees it: changes checked against the class's rules."""
        return SessionView(session, caller, self.rules.policy)

    def relay_path(self, session_id: str, role: str) -> str:
        return f"/{self.relay_key}/s/{session_id}/{role}"

    def view_for_viser_client(self, client: viser.ClientHandle) -> SessionView:
        """The bike a 3D client shows and its rights, from the path the relay opened it with.

        A connection that did not come through the relay (straight to viser's loopback
        port) is closed with 1008 and, meanwhile, shown the shared bike read-only.
        """
        path = request_path(self.viser, client.client_id) or ""
        parts = path.split("?")[0].strip("/").split("/")
        if len(parts) == 4 and secrets.compare_digest(parts[0], self.relay_key) and parts[1] == "s":
            session = self.registry.get(parts[2])  # the real robot is attached there too
            if session is not None:
                role = parts[3]
                caller = ROLE_PATHS.get(role) or (
                    Caller(Role.STUDENT, owns=session.id) if role == "st" else VIEWER)
                return self.view(session, caller)
        close_client(self.viser, client.client_id, CLOSE_POLICY,
                     "open the lab through the web server")
        return self.view(self.registry.main, VIEWER)

    # ---- telemetry sockets of bikes that are gone ----------------------------------------
    def bike_exists(self, session_id: str) -> bool:
        return session_id == self.registry.main.id or any(
            s.id == session_id for s in self.registry.all())
