"""The viser side of the lab: each browser gets its own 3D bike and control panel.

``Lab3D`` builds, for every client that connects, a ``BikeScene`` in ``client.scene``
and a ``Panel`` in ``client.gui``, bound to the session ``session_for_client`` picks for
it (today the one main session; in a classroom, each learner's own).

One display thread serves every client at about 30 Hz. It reads one ``state()``
snapshot per session a pass (a short hold of the session's lock) and sends each view one
batch a pass: the scene's changes and, when it is that view's turn, its plots and
readouts, all inside one ``client.atomic()`` (one WebSocket frame, one wake-up of
viser's loop). Panels take turns (a few per pass, each at 5 to 10 Hz), so no pass is
much longer than another. A change to a session (a slider moved, a push, a reset) wakes
the thread at once to pose that session's views, so a learner sees the effect without
waiting for the next pass (or for the rest of a pass under way); a learner's own control
change is posed by its callback the moment it is applied, without that wake-up. Sending
is queueing: viser's buffers coalesce stale poses, so a stalled browser only misses
frames and never slows a bike.
"""

from __future__ import annotations

import collections
import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import viser

from app.runtime.lessons import LessonBook
from app.runtime.pacer import Pacer
from app.runtime.session import Session, SessionState
from app.viewer.governor import next_rate
from app.viewer.panel import Panel
from app.viewer.panel.camera import DEFAULT_VIEW, VIEWS, set_view
from app.viewer.scene import BikeScene

log = logging.getLogger(__name__)

SCENE_HZ = 30.0
PANEL_EVERY = 3  # plots and readouts at SCENE_HZ / 3 = 10 Hz
MAX_FAILURES = 90  # a view failing for 3 s in a row is dropped
PUSH_MARKS = 20  # pushes remembered per session, for the plots' event marks
EVENT_TIMEOUT_S = 2.0  # a control change not applied within this is not timed


@dataclass
class ClientView:
    """What one browser sees: its scene and panel, and the session they show."""

    client: viser.ClientHandle
    session: Session
    scene: BikeScene
    panel: Panel
    failures: int = 0  # consecutive failed updates
    # Called when the view goes (what its panel's extra folders watch, they stop watching).
    closers: list[Callable[[], None]] = field(default_factory=list)
    # Held while this view is being updated: the display thread and a learner's own
    # callback (which poses the change it just applied) never interleave their batches.
    lock: threading.Lock = field(default_factory=threading.Lock)


class Lab3D:
    """Per-client scenes and panels, and the thread that keeps them moving."""

    def __init__(self, server: viser.ViserServer,
                 session_for_client: Callable[[viser.ClientHandle], Session],
                 rate_hz: float = SCENE_HZ,
                 panel_hooks: list[Callable[[viser.ClientHandle, Session],
                                            Callable[[], None] | None]] | None = None,
                 loop_stats: Callable[[], object] | None = None,
                 lessons: LessonBook | None = None) -> None:
        self.server = server
        self.session_for_client = session_for_client
        # Extra folders added below each client's panel (e.g. the serial robot's); a hook
        # may return a call to make when the client goes (it stops watching what it shows).
        self.panel_hooks = list(panel_hooks or ())
        self.period_s = 1.0 / rate_hz
        self.max_rate_hz = rate_hz
        self._tick_times: collections.deque[float] = collections.deque(maxlen=300)
        self.passes = 0  # passes over every view so far (a change's own pose is not one)
        # The real-time loop's statistics, shown in the teacher's panel.
        self.loop_stats = loop_stats
        self.lessons = lessons  # the lab's lesson book, for each panel's Lessons tab
        self._loop_text = ""
        self._views: dict[int, ClientView] = {}
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._wake = threading.Event()  # a session changed: pose its views now
        self._dirty: set[str] = set()  # the sessions that changed since the last pass
        self._changed_at: dict[str, float] = {}  # when each first changed (perf_counter)
        self._kick_ms: collections.deque[float] = collections.deque(maxlen=200)
        # A learner's control change: when it arrived, by session (perf_counter), and the
        # times from it to the first pose queued after the change was applied (ms).
        self._event_at: dict[str, float] = {}
        self._gui_to_pose_ms: collections.deque[float] = collections.deque(maxlen=200)
        self._thread: threading.Thread | None = None
        self._started = False
        # Keyed by session id: a client may be handed a per-client view of a session.
        self._pushes: dict[str, tuple[float, float]] = {}  # latest push: (N, when)
        self._push_times: dict[str, collections.deque[float]] = {}  # simulated times
        self._watched: dict[str, Session] = {}  # sessions we listen to

    # ---- lifecycle ------------------------------------------------------------------
    def start(self) -> None:
        if self._thread is not None:
            return
        cam = self.server.initial_camera
        cam.position, cam.look_at = VIEWS[DEFAULT_VIEW]
        cam.fov = 0.75
        cam.near = 0.005
        if not self._started:  # viser has no way to unregister: register once
            self.server.on_client_connect(self._on_connect)
            self.server.on_client_disconnect(self._on_disconnect)
            self._started = True
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="bikelab-scene", daemon=True)
        self._thread.start()

    def stop(self, timeout: float = 5.0) -> None:
        self._stop.set()
        self._wake.set()
        with self._lock:
            watched = list(self._watched.values())
            self._watched.clear()
        for session in watched:
            self._unwatch(session)
        if self._thread is not None:
            self._thread.join(timeout)
            self._thread = None

    @property
    def views(self) -> list[ClientView]:
        with self._lock:
            return list(self._views.values())

    # ---- clients ----------------------------------------------------------------------
    def _on_connect(self, client: viser.ClientHandle) -> None:
        session = self.session_for_client(client)
        set_view(client.camera, DEFAULT_VIEW)
        client.gui.configure_theme(control_width="large", show_share_button=False,
                                   brand_color=(28, 126, 214))
        scene = BikeScene(client.scene)
        st = session.state()
        params = session.params
        with client.atomic():
            scene.update(st, params.bike, params.motor.max_torque_nm)
        panel = Panel(client, session, lessons=self.lessons)
        panel.params.on_event = lambda sid=session.id: self._gui_event(sid)
        panel.params.on_applied = lambda sid=session.id: self._gui_applied(sid)
        closers = []
        for hook in self.panel_hooks:
            try:
                closer = hook(client, session)
            except Exception:  # an extra folder must never cost the learner the panel
                log.exception("panel hook failed for client %s", client.client_id)
                continue
            if closer is not None:
                closers.append(closer)
        with self._lock:
            self._views[client.client_id] = ClientView(client, session, scene, panel,
                                                       closers=closers)
            if session.id not in self._watched:
                self._watched[session.id] = session
                session.subscribe(self._session_changed)  # its own lock: safe under ours

    def _gui_event(self, session_id: str) -> None:
        """A learner moved a control of this session (it is about to be applied)."""
        with self._lock:
            self._event_at.setdefault(session_id, time.perf_counter())

    def _gui_applied(self, session_id: str) -> None:
        """A learner's change was just applied, in the callback's own thread: pose that
        session's views here and now rather than wait for the display thread to wake
        (whichever comes first poses it; the other finds nothing left to do)."""
        with self._lock:
            if session_id not in self._changed_at:  # refused, unchanged, or posed already
                return
            self._dirty.discard(session_id)
            changed_at = {session_id: self._changed_at.pop(session_id)}
        self._pose_changed({session_id}, changed_at)

    def _session_changed(self, session: Session) -> None:
        """A session listener: wake the display for it, and note a push the moment it is
        made (it lasts ~5 ms)."""
        with self._lock:
            self._dirty.add(session.id)
            self._changed_at.setdefault(session.id, time.perf_counter())
        self._wake.set()
        st = session.state()
        force = st.push_force_n
        if force != 0.0 and force == force:  # NaN: a runner that cannot push
            self._pushes[session.id] = (force, time.monotonic())
            marks = self._push_times.setdefault(session.id, collections.deque(maxlen=PUSH_MARKS))
            if not marks or st.t_s - marks[-1] > 0.05:
                marks.append(st.t_s)

    def _unwatch(self, session: Session) -> None:
        session.unsubscribe(self._session_changed)

    def _on_disconnect(self, client: viser.ClientHandle) -> None:
        with self._lock:
            view = self._views.pop(client.client_id, None)
        if view is None:
            return
        for close in view.closers:
            try:
                close()
            except Exception:  # the other closers still run
                log.exception("closing a panel folder failed for client %s", client.client_id)
        with self._lock:
            sid = view.session.id
            if any(v.session.id == sid for v in self._views.values()):
                return
            session = self._watched.pop(sid, None)
            self._pushes.pop(sid, None)
            self._push_times.pop(sid, None)
        if session is not None:
            self._unwatch(session)

    # ---- the display thread -----------------------------------------------------------
    def _run(self) -> None:
        clock = time.perf_counter
        pacer = Pacer(self.period_s, clock, self._stop.wait)  # late: skip ahead, never burst
        tick = 0
        while not self._stop.is_set():
            pacer.period_s = self.period_s  # read each tick: the server lowers it under load
            delay = pacer.delay()
            if delay > 0.0 and self._wake.wait(delay):
                self._wake.clear()
                if not self._stop.is_set():
                    self._kick()  # a session changed: its views now, the pass on time
                continue
            pacer.arrived()
            self._tick(tick)
            self._tick_times.append(clock())
            self.passes += 1
            tick += 1

    def _kick(self) -> None:
        """Pose at once the views of the sessions that changed (scene only)."""
        with self._lock:
            dirty, self._dirty = self._dirty, set()
            changed_at, self._changed_at = self._changed_at, {}
        if dirty:
            self._pose_changed(dirty, changed_at)

    def _pose_changed(self, dirty: set[str], changed_at: dict[str, float]) -> None:
        """Pose the views of the sessions in ``dirty`` (scene only), and time them."""
        states: dict[str, SessionState] = {}
        for view in self.views:
            key = view.session.id
            if key not in dirty:
                continue
            try:
                st = states.get(key)
                if st is None:
                    st = states[key] = view.session.state()
                params = view.session.params
                with view.lock, view.client.atomic():
                    view.scene.update(st, params.bike, params.motor.max_torque_nm,
                                      last_push=self._pushes.get(key), force_pose=True)
            except Exception:  # the next pass retries, and counts failures
                continue
        self._posed_after_change(states, changed_at, kicked=True)

    def _posed_after_change(self, posed, changed_at: dict[str, float], kicked: bool) -> None:
        """Time the changes whose sessions' views were just posed (``posed``: their ids)."""
        now = time.perf_counter()
        with self._lock:
            for key in posed:
                if key in changed_at:
                    if kicked:
                        self._kick_ms.append(1000.0 * (now - changed_at[key]))
                    event = self._event_at.pop(key, None)
                    if event is not None and now - event < EVENT_TIMEOUT_S:
                        self._gui_to_pose_ms.append(1000.0 * (now - event))
            for key, event in list(self._event_at.items()):
                if now - event >= EVENT_TIMEOUT_S:  # refused, or never applied
                    del self._event_at[key]

    @property
    def rate_hz(self) -> float:
        """The scene rate asked for (the governor may lower it)."""
        return 1.0 / self.period_s

    def achieved_hz(self) -> float:
        """How many times a second every view was updated, over the last 300 ticks."""
        times = list(self._tick_times)
        if len(times) < 2 or times[-1] <= times[0]:
            return 0.0
        return (len(times) - 1) / (times[-1] - times[0])

    def scene_stats(self) -> dict[str, float]:
        """Views, the rate asked for and achieved, and the p95 of the time from a learner's
        control change arriving to the first pose queued after it was applied (ms, the
        last 200 changes; 0 before any), as ``/api/health``'s ``scene``."""
        events = sorted(self._gui_to_pose_ms)
        return {"views": float(len(self.views)), "target_hz": self.rate_hz,
                "achieved_hz": self.achieved_hz(),
                "control_to_pose_ms_p95": events[int(0.95 * (len(events) - 1))] if events
                else 0.0}

    def display_stats(self) -> dict[str, float]:
        """How long a session's change took to be posed in its views (ms, median and p95
        of the last 200)."""
        kicks = sorted(self._kick_ms)
        return {"change_to_pose_ms_median": kicks[len(kicks) // 2] if kicks else 0.0,
                "change_to_pose_ms_p95": kicks[int(0.95 * (len(kicks) - 1))] if kicks else 0.0}

    def govern(self, new_overruns: int, busy_fraction: float, shared_lock: bool,
               cpu_idle: float | None) -> None:
        """Once a second: the scene rate the governor allows (``app.viewer.governor``)."""
        self.set_rate_hz(next_rate(self.rate_hz, self.max_rate_hz, new_overruns,
                                   busy_fraction, shared_lock, cpu_idle))

    def set_rate_hz(self, hz: float) -> None:
        """Change the scene's update rate (the server lowers it before a bike falls behind)."""
        self.period_s = 1.0 / max(1.0, min(hz, self.max_rate_hz))

    def _loop_line(self) -> str:
        if self.loop_stats is None:
            return ""
        st = self.loop_stats()
        return (f"Loop {st.achieved_hz:.0f} Hz of {st.tick_hz:.0f}, p99 period error "
                f"{st.p99_period_error_ms:.2f} ms, {st.overruns} overruns; scene "
                f"{self.rate_hz:.0f} Hz")

    def _tick(self, tick: int) -> None:
        states: dict[str, SessionState] = {}
        views = self.views
        with self._lock:
            self._dirty.clear()  # this pass poses every view
            changed_at, self._changed_at = self._changed_at, {}
        # Plots and readouts at 10 Hz; with a classroom connected, at 5 Hz. Views take
        # turns (view k on the passes where (tick + k) % panel_every == 0).
        panel_every = PANEL_EVERY if len(views) <= 8 else 2 * PANEL_EVERY
        if tick % panel_every == 0:
            try:
                self._loop_text = self._loop_line()
            except Exception:
                self._loop_text = ""
        for k, view in enumerate(views):
            if self._wake.is_set():  # a change while passing: its views first, not last
                self._wake.clear()
                self._kick()
            try:
                key = view.session.id
                st = states.get(key)
                if st is None:
                    st = states[key] = view.session.state()
                params = view.session.params
                with view.lock, view.client.atomic():  # one batch (one frame) per view per pass
                    view.scene.update(st, params.bike, params.motor.max_torque_nm,
                                      last_push=self._pushes.get(key))
                    if (tick + k) % panel_every == 0:
                        view.panel.refresh(st, loop_text=self._loop_text,
                                           push_times=tuple(self._push_times.get(key, ())))
                view.failures = 0
            except Exception:  # one broken view must not freeze the others
                view.failures += 1
                if view.failures == 1:
                    log.exception("display update failed for client %s",
                                  view.client.client_id)
                if view.failures >= MAX_FAILURES:
                    self._on_disconnect(view.client)
        if changed_at:
            self._posed_after_change(states, changed_at, kicked=False)
