"""The 3D lab on a real viser server, seen by a headless client speaking viser's protocol
(``tests/viser_client.py``)."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator

import pytest
import viser
from viser import _messages
from viser_client import Probe

from app.core.analysis import min_kp
from app.runtime.loop import RealTimeLoop
from app.runtime.runner import InProcessRunner
from app.runtime.session import Session
from app.viewer.lab3d import Lab3D

pytestmark = pytest.mark.timeout(60)


class Rig:
    def __init__(self, sessions: list[Session]) -> None:
        self.sessions = sessions
        self.server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
        self.port = self.server.get_port()
        self.loop = RealTimeLoop(lambda: self.sessions)
        self.loop.start()
        self._next = 0
        self._assign_lock = threading.Lock()
        self.lab = Lab3D(self.server, self._session_for)
        self.lab.start()

    def _session_for(self, client: viser.ClientHandle) -> Session:
        with self._assign_lock:  # clients in connection order get sessions in order
            s = self.sessions[min(self._next, len(self.sessions) - 1)]
            self._next += 1
            return s

    def stop(self) -> None:
        self.lab.stop()
        self.loop.stop()
        self.server.stop()


@pytest.fixture
def rig() -> Iterator[Rig]:
    r = Rig([Session(InProcessRunner(seed=1, lean_deg=1.0))])
    yield r
    r.stop()


def _upright_for(probe: Probe, seconds: float, within_deg: float = 0.5) -> bool:
    deadline = time.monotonic() + 8.0
    since = None
    while time.monotonic() < deadline:
        lean = probe.lean_deg()
        if lean is not None and abs(lean) < within_deg:
            since = since or time.monotonic()
            if time.monotonic() - since >= seconds:
                return True
        else:
            since = None
        time.sleep(0.05)
    return False


def test_client_gets_the_bike_and_it_leans_with_a_push_then_stands_up(rig: Rig):
    probe = Probe(rig.port)
    try:
        parts = {"/bike", "/bike/reaction_wheel/disc", "/bike/chassis",
                 "/bike/road_wheel_front", "/bike/road_wheel_rear", "/bike/motor", "/bike/imu",
                 "/bike/ballast", "/true_up", "/est_up", "/ground"}
        # The scene comes in several frames (viser sends at most 128 messages in one).
        probe.wait_for(lambda _: parts <= probe.node_names())
        assert _upright_for(probe, 0.5), "the bike should settle upright before the push"

        rig.sessions[0].push(0.05)  # to the left: positive lean
        peak = probe.wait_for(lambda _: (lean := probe.lean_deg()) is not None
                              and lean > 1.0 and lean, timeout=20.0)
        assert peak > 1.0
        # The push arrow shows for a moment.
        probe.wait_for(lambda ms: any(m["type"] == "SetSceneNodeVisibilityMessage"
                                      and m["name"] == "/push" and m["visible"] for m in ms),
                       timeout=20.0)
        assert _upright_for(probe, 0.5), "the bike should recover and stand upright"
        # The reaction wheel turned (its pose is sent relative to the frame).
        assert probe.lean_deg("/bike/reaction_wheel") is not None
    finally:
        probe.close()


def test_panel_is_generated_from_the_schema_and_drives_the_session(rig: Rig):
    probe = Probe(rig.port)
    session = rig.sessions[0]
    try:
        kp = probe.wait_for(lambda _: _try(lambda: probe.gui("Lean gain Kp")))
        assert kp["props"]["label"] == "Lean gain Kp (N·m/rad)"
        assert kp["props"]["min"] == 0.0 and kp["props"]["max"] == 10.0
        bound = min_kp(session.params)  # the default pid_wheel's, with its Kd and Kw
        assert any(abs(mark["value"] - round(bound, 2)) < 1e-9 for mark in kp["props"]["_marks"])
        probe.wait_for(lambda _: any(f"Kp must exceed **{bound:.2f} N·m/rad**" in c
                                     for c in probe.markdown_contents()))
        for label in ("Lean-rate gain Kd", "Integral gain Ki", "Wheel-speed gain Kw",
                      "Seed law gain c", "Accelerometer smoothing α", "Torque constant k_t",
                      "Battery voltage", "Current limit", "Frame mass", "Ballast height"):
            probe.gui(label)
        probe.gui("Frame roll inertia", "GuiNumberMessage")  # spans decades: typed, not slid
        probe.gui("Controller", "GuiDropdownMessage")
        probe.gui("Lean estimator", "GuiDropdownMessage")
        assert any(m["type"] == "GuiUplotMessage" for m in probe.snapshot())
        probe.wait_for(lambda _: any("| S1 | S2 | S3 | S4 | Result |" in c
                                     for c in probe.markdown_contents()))

        # A slider change reaches the session at once.
        probe.send(_messages.GuiUpdateMessage(kp["uuid"], {"value": 2.5}))
        probe.wait_for(lambda _: session.params.controller.kp_nm_rad == 2.5, timeout=20.0)

        # Below the bound the panel warns.
        probe.send(_messages.GuiUpdateMessage(kp["uuid"], {"value": 0.3}))
        probe.wait_for(lambda _: any("Kp = 0.30 is below" in c and "cannot balance" in c
                                     for c in probe.markdown_contents()), timeout=20.0)

        # A refused value changes nothing, says why, and the slider snaps back.
        rate = probe.gui("Control loop rate")
        before = session.params_version
        sent_at = len(probe.snapshot())
        probe.send(_messages.GuiUpdateMessage(rate["uuid"], {"value": 210}))
        probe.wait_for(lambda _: any("Not applied" in c and "multiple" in c
                                     for c in probe.markdown_contents()), timeout=20.0)
        assert session.params.controller.rate_hz == 200
        assert session.params_version == before
        # The server writes the value in force back to the control (our own 210 is
        # never echoed to us, so any update for it after the send is the snap-back).
        probe.wait_for(lambda ms: any(
            m["type"] == "GuiUpdateMessage" and m["uuid"] == rate["uuid"]
            and m["updates"].get("value") == 200 for m in ms[sent_at:]), timeout=20.0)

        # A change made elsewhere (the API) moves the control.
        kd = probe.gui("Lean-rate gain Kd")
        session.update_params({"controller": {"kd_nm_s_rad": 0.123}})
        probe.wait_for(lambda _: probe.gui_value(kd["uuid"]) == 0.123, timeout=20.0)
    finally:
        probe.close()


def test_a_fallen_bike_turns_red(rig: Rig):
    probe = Probe(rig.port)
    session = rig.sessions[0]
    try:
        probe.wait_for(lambda _: probe.color_of("/bike/chassis") is not None)
        assert probe.color_of("/bike/chassis") != (220, 50, 47)
        session.update_params({"controller": {"kind": "off"}})
        session.reset(5.0)
        probe.wait_for(lambda _: probe.color_of("/bike/chassis") == (220, 50, 47), timeout=8.0)
        probe.wait_for(lambda _: any("FALLEN" in c for c in probe.markdown_contents()),
                       timeout=20.0)
    finally:
        probe.close()


def test_each_client_shows_its_own_session():
    rig = Rig([Session(InProcessRunner(seed=1, lean_deg=0.0)),
               Session(InProcessRunner(seed=2, lean_deg=0.0))])
    a = Probe(rig.port)
    try:
        a.wait_for(lambda _: a.lean_deg() is not None)
        b = Probe(rig.port)
        try:
            b.wait_for(lambda _: b.lean_deg() is not None)
            rig.sessions[1].push(0.06)  # about 3° of swing
            b.wait_for(lambda _: (lean := b.lean_deg()) is not None and lean > 1.0,
                       timeout=20.0)
            assert abs(a.lean_deg()) < 0.5
        finally:
            b.close()
    finally:
        a.close()
        rig.stop()


def _try(fn):
    try:
        return fn()
    except KeyError:
        return None


def _prop(probe: Probe, uuid: str, key: str):
    """A control's property as last sent (at creation, then by updates)."""
    value = None
    for m in probe.snapshot():
        if m.get("uuid") != uuid:
            continue
        if "props" in m and key in m["props"]:
            value = m["props"][key]
        elif m["type"] == "GuiUpdateMessage" and key in m["updates"]:
            value = m["updates"][key]
    return value


def test_controls_that_do_not_act_are_hidden_and_locked_ones_disabled(rig: Rig):
    probe = Probe(rig.port)
    session = rig.sessions[0]
    try:
        kp = probe.wait_for(lambda _: _try(lambda: probe.gui("Lean gain Kp")))
        seed = probe.wait_for(lambda _: _try(lambda: probe.gui("Seed law gain c")))
        lqr = probe.wait_for(lambda _: _try(lambda: probe.gui("Largest lean tolerated")))
        probe.wait_for(lambda _: _prop(probe, seed["uuid"], "visible") is False, timeout=5)
        assert _prop(probe, kp["uuid"], "visible") is True
        assert _prop(probe, lqr["uuid"], "visible") is False
        for kind, shown, hidden in (("seed", seed, kp), ("lqr", lqr, kp), ("off", None, kp)):
            session.update_params({"controller": {"kind": kind}})
            probe.wait_for(lambda _, h=hidden: _prop(probe, h["uuid"], "visible") is False,
                           timeout=5)
            if shown is not None:
                probe.wait_for(lambda _, s=shown: _prop(probe, s["uuid"], "visible") is True,
                               timeout=5)
        session.update_params({"controller": {"kind": "pid_wheel"}})
        probe.wait_for(lambda _: _prop(probe, kp["uuid"], "visible") is True, timeout=5)

        kd = probe.wait_for(lambda _: _try(lambda: probe.gui("Lean-rate gain Kd")))
        session.locked = frozenset({"controller.kd_nm_s_rad"})
        probe.wait_for(lambda _: _prop(probe, kd["uuid"], "disabled") is True, timeout=5)
        assert str(_prop(probe, kd["uuid"], "label")).endswith("locked")
        session.locked = frozenset()
        probe.wait_for(lambda _: _prop(probe, kd["uuid"], "disabled") is False, timeout=5)
    finally:
        probe.close()


def test_the_beginners_controls_have_their_hints_written_out(rig: Rig):
    from app.core.params import fields

    probe = Probe(rig.port)
    try:
        probe.wait_for(lambda _: _try(lambda: probe.gui("Download my CSV", "GuiButtonMessage")))
        shown = {m["props"]["_markdown"] for m in probe.snapshot()
                 if m["type"] == "GuiMarkdownMessage" and m["props"].get("visible")}
        for f in fields():
            if f.beginner:
                assert any(f.description in text for text in shown), f.name
    finally:
        probe.close()


def test_loop_statistics_are_in_the_teachers_panel_only():
    from app.web.access import TEACHER, Caller, Policy, Role, SessionView

    session = Session(InProcessRunner(seed=1))
    # The teacher's view, a student's, and a bare session (not a caller's view: no rights).
    views = iter([SessionView(session, TEACHER, lambda: Policy()),
                  SessionView(session, Caller(Role.STUDENT, owns=session.id), lambda: Policy()),
                  session])
    rig = Rig([session])
    rig.lab.session_for_client = lambda client: next(views)
    rig.lab.loop_stats = rig.loop.stats
    teacher = Probe(rig.port)
    try:
        teacher.wait_for(lambda _: any("Loop statistics" in m for m in teacher.markdown_contents()),
                         timeout=20)
        student = Probe(rig.port)
        try:
            student.wait_for(lambda _: _try(lambda: student.gui("Download my CSV",
                                                                "GuiButtonMessage")), timeout=20)
            time.sleep(2.0)
            assert not any("Loop statistics" in m or "p99" in m
                           for m in student.markdown_contents())
        finally:
            student.close()
        bare = Probe(rig.port)  # not a caller's view: the panel fails closed
        try:
            bare.wait_for(lambda _: _try(lambda: bare.gui("Download my CSV",
                                                          "GuiButtonMessage")), timeout=20)
            time.sleep(2.0)
            assert not any("Loop statistics" in m for m in bare.markdown_contents())
        finally:
            bare.close()
    finally:
        teacher.close()
        rig.stop()


def test_a_crooked_imu_explains_the_standing_wheel_speed():
    from app.core.params import LabParams, apply_patch

    params = apply_patch(LabParams(), {"bike": {"imu_offset_deg": 1.0}})
    session = Session(InProcessRunner(params, seed=1))
    rig = Rig([session])
    probe = Probe(rig.port)
    try:
        session.pause()  # five simulated seconds at once: the wheel has settled by then
        for _ in range(2):
            session.single_step(500)
        def settled_note(_):
            # The panel may first show the note while the wheel is still spinning up.
            note = next((m for m in probe.markdown_contents() if "The wheel keeps turning" in m), None)
            if note is None:
                return None
            turning = float(note.split("turning at ")[1].split(" rad/s")[0])
            return note if -70 < turning < -40 else None

        note = probe.wait_for(settled_note, timeout=20)
        assert "+1.0° crooked" in note and "−Kp·offset/Kw = -52 rad/s" in note
    finally:
        probe.close()
        rig.stop()


def test_my_csv_downloads_the_bikes_telemetry(rig: Rig):
    from app.core.row import csv_header

    probe = Probe(rig.port)
    try:
        button = probe.wait_for(lambda _: _try(lambda: probe.gui("Download my CSV",
                                                                 "GuiButtonMessage")))
        time.sleep(0.5)
        probe.send(_messages.GuiUpdateMessage(button["uuid"], {"value": True}))
        start = probe.wait_for(lambda ms: next((m for m in ms
                                                if m["type"] == "FileTransferStartDownload"), None))
        assert start["filename"] == "bikelab-telemetry.csv"
        parts = probe.wait_for(lambda ms: (p := [m for m in ms if m["type"] == "FileTransferPart"
                                                 and m["transfer_uuid"] == start["transfer_uuid"]])
                               and len(p) == start["part_count"] and p)
        body = b"".join(m["content"] for m in sorted(parts, key=lambda m: m["part_index"]))
        text = body.decode()
        assert text.startswith(csv_header()) and len(text.splitlines()) > 10
    finally:
        probe.close()


def _kp_marks(probe: Probe, uuid: str):
    """The Kp slider's marks as last sent: (value, label) pairs."""
    marks = None
    for m in probe.snapshot():
        if m.get("uuid") != uuid:
            continue
        if m["type"] == "GuiSliderMessage":
            marks = m["props"]["_marks"]
        elif m["type"] == "GuiUpdateMessage" and "_marks" in m["updates"]:
            marks = m["updates"]["_marks"]
    return [(mk["value"], mk["label"]) for mk in marks or ()]


def test_the_kp_mark_shows_the_bound_of_the_controller_in_force(rig: Rig):
    """pid_wheel's least Kp (≈0.69 with its Kd and Kw) is more than m·g·l (0.63): the mark,
    its label and the note follow the controller and its gains; off and seed get no mark."""
    probe = Probe(rig.port)
    session = rig.sessions[0]
    mgl = session.params.derived()["min_kp_nm_rad"]
    kd0 = session.params.controller.kd_nm_s_rad
    try:
        kp = probe.wait_for(lambda _: _try(lambda: probe.gui("Lean gain Kp")))
        bound = min_kp(session.params)
        assert 0.66 < bound < 0.73 and bound > mgl + 0.03
        probe.wait_for(lambda _: (round(bound, 2), "min (Kd, Kw)") in _kp_marks(probe, kp["uuid"]))
        assert (10.0, "10") in _kp_marks(probe, kp["uuid"])
        assert not any(abs(v - round(mgl, 2)) < 1e-9 for v, _ in _kp_marks(probe, kp["uuid"]))
        probe.wait_for(lambda _: any(f"Kp must exceed **{bound:.2f} N·m/rad** (pid_wheel" in c
                                     for c in probe.markdown_contents()))

        # Another Kd moves the bound (the mark is the loop's, not a constant).
        session.update_params({"controller": {"kd_nm_s_rad": 0.15}})
        moved = min_kp(session.params)
        assert abs(moved - bound) > 0.005
        probe.wait_for(lambda _: (round(moved, 2), "min (Kd, Kw)") in _kp_marks(probe, kp["uuid"]))

        # pid: nothing else holds the bike, the bound is m·g·l.
        session.update_params({"controller": {"kind": "pid"}})
        probe.wait_for(lambda _: _kp_marks(probe, kp["uuid"]) == [(round(mgl, 2), "m·g·l"),
                                                                 (10.0, "10")])
        probe.wait_for(lambda _: any(f"Kp must exceed **{mgl:.2f} N·m/rad** (m·g·l)" in c
                                     for c in probe.markdown_contents()))

        # off and seed: Kp does not act, no bound is marked.
        for kind in ("off", "seed"):
            session.update_params({"controller": {"kind": kind}})
            probe.wait_for(lambda _: _kp_marks(probe, kp["uuid"]) == [(10.0, "10")])
        session.update_params({"controller": {"kind": "pid_wheel", "kd_nm_s_rad": kd0}})
        probe.wait_for(lambda _: (round(min_kp(session.params), 2), "min (Kd, Kw)")
                       in _kp_marks(probe, kp["uuid"]))
    finally:
        probe.close()
