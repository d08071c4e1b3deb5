"""The real robot on a serial link as a Runner: the lab's Session drives it like a bike.

``SerialRunner`` holds the link (connect, supervise, reconnect), the robot's mode, its
parameter writes and its gains file. The Lab builds it, then the
``app.runtime.session.Session`` over it (id ``robot``) that every display and UI uses;
``session`` is that Session. While connected that session is attached to the registry
under the id ``robot``, so ``/lab/?session=robot`` shows the real robot in the same 3D
view, plots and panel.

- **Tune mode** (the robot's boot mode): the robot runs its own controller; its TEL frames
  drive the display. A change to a parameter the robot holds is a SET, shown as applied
  only when its ACK arrives, with the value the robot echoed. A NAK or a final timeout
  raises ``RobotWriteError`` (a ValueError: the panel reports it and snaps back) and
  changes nothing. A parameter the robot does not hold is refused.
- **Passthrough**: the robot streams raw counts (RAW, every loop); on each frame the
  server's ``control.brain.Brain`` computes the bridge command and sends it back at once
  (on the reader thread). The robot's watchdog stops the wheel if commands stop.
  Estimator and controller settings then belong to the server's brain, so any estimator
  or controller of the lab (DCM, LQR included) runs on the real bike.
- **The link**: a supervisor thread sends a heartbeat every ``HEARTBEAT_S``; when the
  robot stops answering (unplugged, the emulator gone) the status says so, and it tries
  to connect again every ``RETRY_S`` until it is back, then restores the chosen mode.

A real robot has no true lean, wheel speed or motor torque: its rows carry NaN there,
and the estimates (the robot's own in tune mode, the server brain's in passthrough) and
the torque asked for beside them; nor does it measure its current. Its only command is
a parameter change: it cannot be pushed, reset, paused, stepped, slowed or given a
calibration from here (``refusals`` says why, and the Session refuses those with that
reason). Who may drive it is the web layer's rule.

The address checks and the link's errors are in ``app.robot.link``, the values as text
and the gains file in ``app.robot.gains``. What is left here (over 600 lines) is one
state machine: link, mode, writes and frames share one lock and one client, and a part
taken out would reach back into the others. Displays that show the link's state
subscribe with ``watch_status`` and unsubscribe themselves when they close.
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from app.core import actions
from app.core.params import LabParams, ParamError, apply_patch, field_index, flatten, unflatten
from app.core.row import Row
from app.core.simbike import brain_config
from app.robot import protocol as proto
from app.robot.client import RobotClient, RobotError, RobotTimeout
from app.robot.gains import ROBOT_FIELDS, gains_text, parse_gains, value_for, wire
from app.robot.link import (
    AlreadyConnected,
    LinkFailed,
    NotConnected,
    RobotWriteError,
    check_host,
    check_url,
)
from app.robot.table import FIRMWARE_RATE_HZ
from app.runtime.runner import RowSink
from app.runtime.session import Session
from app.runtime.status import Link, LinkInfo
from control.brain import Brain
from control.calibration import Calibration

ROBOT_ID = "robot"
MODES = ("tune", "pass", "stop")
TEL_HZ = 50
HEARTBEAT_S = 0.25
RETRY_S = 1.0
LAB_FIELDS = field_index()
HOST_SECTIONS = ("estimator.", "controller.")  # the server's brain in passthrough


_REAL_TIME = "a real robot runs in real time: it cannot be paused"
_SELF_CAL = "the robot calibrates itself (CAL over serial); nothing was changed"
REFUSALS: Mapping[type[actions.Action], str] = {
    actions.Push: "a real robot cannot be pushed from here: give it a nudge by hand",
    actions.Reset: "a real robot cannot be stood up from here: stand it up by hand "
           "(or use the robot's mode: stop, then tune)",
    actions.Pause: _REAL_TIME, actions.Resume: _REAL_TIME, actions.Step: _REAL_TIME,
    actions.Speed: "a real robot runs in real time: its speed is 1×",
    actions.SetCalibration: _SELF_CAL, actions.Calibrate: _SELF_CAL,
}


class SerialRunner:
    """One real robot over a serial link; ``session`` shows and tunes it like a bike."""

    kind = "serial"
    capabilities: frozenset[type[actions.Action]] = frozenset({actions.SetParams})
    refusals = REFUSALS
    paused = False  # a real robot keeps its own time, at 1×
    speed = 1.0

    def __init__(self, registry=None, *, base_params: LabParams | None = None,
                 timeout_s: float = 0.3, retries: int = 3, ready_timeout_s: float = 3.0,
                 robot_hosts: frozenset[str] = frozenset()) -> None:
        self.registry = registry
        self.robot_hosts = robot_hosts  # socket:// hosts besides loopback (BIKELAB_ROBOT_HOSTS)
        self.id = ROBOT_ID
        self.lock = threading.RLock()
        self.base_params: LabParams = (base_params or getattr(registry, "base_params", None)
                                       or LabParams())
        self.params: LabParams = self.base_params  # the values in force (the robot's echo)
        self.calibration = Calibration(source="robot")
        self._sink: RowSink | None = None
        self.timeout_s, self.retries, self.ready_timeout_s = timeout_s, retries, ready_timeout_s

        self.client: RobotClient | None = None
        self.url: str | None = None
        self.mode = "tune"  # the mode the teacher chose
        self.link_state = "disconnected"  # disconnected | connecting | connected | lost
        self.last_error = ""
        self.link_losses = 0
        self.reconnects = 0
        self.events: deque[str] = deque(maxlen=50)  # the link's history, for the status
        self._host: dict[str, Any] = {}  # passthrough: estimator/controller for our brain
        self.brain: Brain | None = None
        self._stop = threading.Event()
        self._supervisor: threading.Thread | None = None
        self._connect_lock = threading.Lock()
        self._status_views: list[Callable[[], None]] = []  # replaced, never mutated
        self._tel: proto.Telemetry | None = None
        self._raw: proto.RawFrame | None = None
        self._pass = _PassStats()

    @property
    def session(self) -> Session:
        """The Session over this runner (the one that started it)."""
        if not isinstance(self._sink, Session):
            raise LookupError("no Session drives this robot yet")
        return self._sink

    # ---- the Runner interface ------------------------------------------------------------
    def start(self, sink: RowSink) -> Calibration:
        self._sink = sink
        with self.lock:
            self._reset_display()
        return self.calibration

    def apply(self, command: actions.Action) -> LabParams:
        if not isinstance(command, actions.SetParams):
            raise TypeError(f"not a command the robot takes: {command!r}")
        current = flatten(self.params.model_dump())
        changed = {k: v for k, v in flatten(command.params.model_dump()).items()
                   if current.get(k) != v}
        return self._write(changed)

    def tick(self, tick_s: float) -> int:
        return 0  # the robot keeps its own time

    def link(self) -> LinkInfo:
        state = {"connected": Link.UP, "connecting": Link.CONNECTING, "lost": Link.LOST,
                 "disconnected": Link.DOWN}[self.link_state]
        who = "the server's brain" if self.mode == "pass" else "its own controller"
        note = (f"real robot on {who}, {self.status_text()}" if state is Link.UP
                else f"real robot, {self.status_text()}")
        return LinkInfo(state, stopped=self.mode == "stop", note=note)

    def close(self) -> None:
        self.disconnect()

    # ---- the link ----------------------------------------------------------------------
    @property
    def connected(self) -> bool:
        return self.link_state == "connected" and self.client is not None

    def status_text(self) -> str:
        if self.link_state == "connected":
            return f"connected ({self.mode}) to {self.url}"
        if self.link_state == "connecting":
            return f"connecting to {self.url}…"
        if self.link_state == "lost":
            why = f": {self.last_error}" if self.last_error else ""
            return f"link lost, retrying… ({self.url}{why})"
        return "not connected" + (f" (last error: {self.last_error})" if self.last_error else "")

    def connect(self, url: str, mode: str = "tune") -> None:
        """Open ``url``, wait for READY, read every value back; LinkFailed if it cannot,
        HostRefused (before opening anything) for a socket:// host not loopback nor allowed."""
        url = check_host(check_url(url), self.robot_hosts)
        if mode not in MODES:
            raise ValueError(f"mode must be one of {', '.join(MODES)}")
        with self._connect_lock:
            if self.link_state != "disconnected":  # a second port would drop this one: refuse
                raise AlreadyConnected(f"already {self.status_text()}: disconnect first")
            self._shutdown(restore_tune=True)
            self.url, self.mode = url, mode
            with self.lock:
                self._reset_display()
            self.link_state = "connecting"
            self._status_changed()
            try:
                client = self._open(url)
                self._install(client)
            except RobotError as exc:
                self._drop_client()
                self.link_state, self.last_error = "disconnected", str(exc)
                self._status_changed()
                raise LinkFailed(str(exc)) from None
            self._stop.clear()
            self._supervisor = threading.Thread(target=self._supervise, name="robot-link",
                                                daemon=True)
            self._supervisor.start()
            if self.registry is not None:
                self.registry.attach(self.session)

    def disconnect(self) -> None:
        """Close the link (a robot in passthrough goes back to its own controller)."""
        with self._connect_lock:
            self._shutdown(restore_tune=True)
            if self.registry is not None:
                self.registry.detach(self.id)
            self.link_state = "disconnected"
            self.last_error = ""
            self._status_changed()

    def _shutdown(self, restore_tune: bool) -> None:
        self._stop.set()
        if self._supervisor is not None and self._supervisor is not threading.current_thread():
            self._supervisor.join(5)
        self._supervisor = None
        client, self.client = self.client, None
        if client is not None:
            client.on_raw = client.on_telemetry = None
            if restore_tune and self.link_state == "connected":
                try:
                    if self.mode == "pass":
                        client.mode("tune")
                    client.telemetry_rate(0)
                except RobotError:
                    pass
            client.close()

    def _open(self, url: str) -> RobotClient:
        client = RobotClient(url, timeout_s=self.timeout_s, retries=self.retries,
                             ready_timeout_s=self.ready_timeout_s)
        try:
            client.connect()
        except RobotError:
            client.close()
            raise
        return client

    def _drop_client(self) -> None:
        client, self.client = self.client, None
        if client is not None:
            client.on_raw = client.on_telemetry = None
            client.close()

    def _install(self, client: RobotClient, reconnect: bool = False) -> None:
        """A fresh connection: its values, the chosen mode, the display callbacks."""
        self.client = client
        client.on_event = self._on_robot_event
        with self.lock:  # robot time goes on across a reconnection
            self._tel = self._raw = None
            self._last_cycle = None
        self._enter_mode(self.mode)
        with self.lock:
            self._sync_params()
        if reconnect:
            self.reconnects += 1
        self.link_state, self.last_error = "connected", ""
        self._log(self.status_text())
        self._status_changed()

    def _supervise(self) -> None:
        while not self._stop.wait(HEARTBEAT_S if self.link_state == "connected" else RETRY_S):
            client = self.client
            if self.link_state == "connected" and client is not None:
                try:
                    hb = client.heartbeat()
                    self._refresh_views()  # the panel's line of the robot's loop figures
                    if self.mode == "pass" and hb.get("mode") == "stop":
                        # The robot's staged failsafe disarmed it after a stall of the link
                        # (EVT LATE, WDT, DISARM); the teacher still wants passthrough.
                        self._log("the robot disarmed after the link stalled: passthrough again")
                        self._enter_mode("pass")
                    if client.reset_detected.is_set():  # it rebooted: RAM values are back
                        client.reset_detected.clear()
                        client.reload()
                        self._enter_mode(self.mode)
                        with self.lock:
                            self._sync_params()
                        self._status_changed()
                except RobotError as exc:
                    self._lost(str(exc))
                continue
            try:  # lost: try again
                client = self._open(self.url or "")
            except RobotError as exc:
                self.last_error = str(exc)
                self._status_changed()
                continue
            if self._stop.is_set():
                client.close()
                return
            try:
                self._install(client, reconnect=True)
            except RobotError as exc:
                self._drop_client()
                self.last_error = str(exc)
                self._status_changed()
                continue
        self._refresh_views()

    def _lost(self, reason: str) -> None:
        self._drop_client()
        self.link_state, self.last_error = "lost", reason
        self.link_losses += 1
        self._log(f"link lost: {reason}")
        self._status_changed()

    def _enter_mode(self, mode: str) -> None:
        client = self.client
        if client is None:
            raise NotConnected("no robot is connected")
        if mode == "pass":
            cal = client.calibrate("SHOW")  # ('SHOW', sx, sy, sz, bx, by, bz, gx, gy, gz)
            n = [float(x) for x in cal[1:10]]
            accel = (tuple(n[0:3]), tuple(n[3:6]))
            if client.values.get("estimator.accel_calibration", None) is not None and \
                    client.values["estimator.accel_calibration"].text == "nominal":
                accel = (Calibration().accel_sensitivity, Calibration().accel_bias)
            with self.lock:
                self.calibration = Calibration(accel[0], accel[1], tuple(n[6:9]), source="robot")
                if self._sink is not None:
                    self._sink.adopt(calibration=self.calibration)
                self._host = {}
                self._sync_params()
                self.brain = Brain(brain_config(self.params, self.calibration))
                self._pass = _PassStats()
            client.on_telemetry = None
            client.on_raw = self._on_raw
            client.telemetry_rate(0)
            client.mode("pass")
        else:
            client.on_raw = None
            client.on_telemetry = self._on_telemetry
            if mode == "stop":
                client.stop()
            else:
                client.mode("tune")
            client.telemetry_rate(TEL_HZ)
            with self.lock:
                self._host = {}
                self.brain = None
                self._sync_params()

    def set_mode(self, mode: str) -> str:
        """tune: the robot's own controller; pass: the server's brain; stop: the wheel stops."""
        if mode not in MODES:
            raise ValueError(f"mode must be one of {', '.join(MODES)}")
        if not self.connected:
            raise NotConnected("no robot is connected")
        old = self.mode
        self.mode = mode
        try:
            self._enter_mode(mode)
        except RobotError:
            self.mode = old
            try:
                self._enter_mode(old)
            except RobotError:
                pass
            raise
        self._status_changed()
        return mode

    # ---- frames from the robot (reader thread) -------------------------------------------
    def _reset_display(self) -> None:
        self._tel = None
        self._raw = None
        self._t_s = 0.0
        self._last_cycle: int | None = None
        self._wheel_angle = 0.0
        self._pass = _PassStats()
        if self._sink is not None:
            self._sink.restart(FIRMWARE_RATE_HZ)
            self._sink.put(Row.unknown(  # nothing heard yet
                t_s=0.0, lean_est_deg=0.0, lean_rate_deg_s=0.0, wheel_speed_est_rad_s=0.0,
                wheel_angle_rad=0.0, torque_demand_nm=0.0).values())

    def _advance(self, cycle: int) -> float:
        """Robot time from its loop counter (it wraps at 65536)."""
        dt = 1.0 / FIRMWARE_RATE_HZ
        if self._last_cycle is not None:
            dt = ((cycle - self._last_cycle) & 0xFFFF) / FIRMWARE_RATE_HZ or dt
            dt = min(dt, 0.1)
        self._last_cycle = cycle
        self._t_s += dt
        return dt

    def _on_telemetry(self, tel: proto.Telemetry) -> None:
        with self.lock:
            dt = self._advance(tel.cycle)
            self._tel = tel
            self._wheel_angle += tel.wheel_speed_rad_s * dt
            row = Row.unknown(
                t_s=self._t_s, lean_est_deg=tel.lean_deg, lean_rate_deg_s=tel.lean_rate_deg_s,
                wheel_speed_est_rad_s=tel.wheel_speed_rad_s, wheel_angle_rad=self._wheel_angle,
                pwm_duty=tel.pwm, in1=tel.in1, in2=tel.in2, torque_demand_nm=tel.torque_nm,
                armed=int(tel.armed))
        if self._sink is not None:
            self._sink.put(row.values())

    def _on_raw(self, raw: proto.RawFrame) -> None:
        """Passthrough: raw counts in, the server brain's command straight back out."""
        t0 = time.perf_counter()
        client = self.client
        with self.lock:
            brain = self.brain
            self._pass.raw += 1
            if brain is None:
                return
            dt = self._advance(raw.cycle)
            cmd = brain.update(raw, 1.0 / FIRMWARE_RATE_HZ if dt > 0.05 else dt)
        if client is not None:
            try:
                client.command(cmd.in1, cmd.in2, cmd.pwm)
            except RobotError:
                return
        t1 = time.perf_counter()
        with self.lock:
            st = self._pass
            st.commands += 1
            st.cycle_s.append(t1 - t0)
            tripped = raw.watchdog
            if tripped and not st.tripped:
                st.watchdog_trips += 1
            st.tripped = tripped
            self._raw = raw
            self._wheel_angle += brain.wheel_speed_rad_s * dt
            row = Row.unknown(
                t_s=self._t_s, lean_est_deg=math.degrees(brain.lean_rad),
                gravity_lean_deg=math.degrees(brain.gravity_lean_rad),
                lean_rate_deg_s=math.degrees(brain.lean_rate_rad_s),
                wheel_speed_est_rad_s=brain.wheel_speed_rad_s, wheel_angle_rad=self._wheel_angle,
                pwm_duty=raw.pwm, in1=raw.in1, in2=raw.in2,
                torque_demand_nm=brain.torque_demand_nm,
                armed=int(raw.armed and not raw.watchdog), watchdog=int(raw.watchdog))
        if self._sink is not None:
            self._sink.put(row.values())

    # ---- parameters ----------------------------------------------------------------------
    def _sync_params(self) -> None:
        """``params``: the lab's defaults, the robot's echoed values, our brain's settings."""
        client = self.client
        flat = {}
        if client is not None:
            flat = {n: value_for(n, pv.text) for n, pv in client.values.items()
                    if n in LAB_FIELDS}
        if self.mode == "pass":
            flat.update(self._host)
        try:
            new = apply_patch(self.base_params, unflatten(flat))
        except ParamError:  # one value the lab would refuse: lay them over one by one
            new = self.base_params
            for n, v in flat.items():
                try:
                    new = apply_patch(new, unflatten({n: v}))
                except ParamError:
                    pass
        self.params = new
        if self.brain is not None:
            self.brain.configure(brain_config(self.params, self.calibration))
        if self._sink is not None:
            self._sink.adopt(params=new)

    def robot_values(self) -> dict[str, dict[str, str]]:
        client = self.client
        if client is None:
            return {}
        return {n: {"value": pv.text, "lo": pv.lo, "hi": pv.hi, "unit": pv.unit}
                for n, pv in client.values.items()}

    def set(self, name: str, value: Any) -> str:
        """Write one robot value; returns the value it echoed, or raises RobotWriteError."""
        client = self.client
        if client is None or not self.connected:
            raise NotConnected("no robot is connected")
        if name not in ROBOT_FIELDS:
            raise RobotWriteError(name, "unknown", f"{name} is not a parameter the robot holds")
        if isinstance(value, float) and not math.isfinite(value):
            raise RobotWriteError(name, "value", f"{name}: the value must be a finite number")
        try:
            result = client.set(name, value)
        except RobotTimeout:
            raise RobotWriteError(name, "timeout", f"{name}: the robot did not answer; "
                                  "nothing is shown as applied") from None
        except RobotError as exc:
            raise RobotWriteError(name, "link", f"{name}: {exc}") from None
        with self.lock:
            self._sync_params()
        if not result.ok:
            bounds = f"{result.lo} to {result.hi} {result.unit}".strip() if result.lo else ""
            if result.reason == "choice":
                bounds = "the firmware runs " + result.unit.replace("|", ", ")
            why = {"range": "out of range", "conflict": "conflicts with another value",
                   "choice": "not a choice the firmware implements",
                   "value": "not a valid value"}.get(result.reason, result.reason)
            msg = f"the robot refused {name} = {wire(value)}: {why}"
            if bounds:
                msg += f" ({bounds})"
            if result.value:
                msg += f"; in force: {result.value}"
            raise RobotWriteError(name, result.reason, msg, result.lo, result.hi, result.unit,
                                  result.value)
        return result.value

    def _write(self, flat: dict[str, Any]) -> LabParams:
        """Robot writes (ACKed), or our brain's settings; the parameters then in force."""
        if not self.connected:
            raise NotConnected("no robot is connected: connect it first")
        host = {n: v for n, v in flat.items()
                if self.mode == "pass" and n.startswith(HOST_SECTIONS)}
        robot = {n: v for n, v in flat.items() if n not in host}
        foreign = sorted(n for n in robot if n not in ROBOT_FIELDS)
        if foreign:
            where = ("in tune mode the robot runs its own controller; switch to passthrough "
                     "to run the lab's estimators and controllers on it"
                     if any(n.startswith(HOST_SECTIONS) for n in foreign)
                     else "it only exists in the simulation")
            raise ValueError(f"the robot does not hold {', '.join(foreign)} ({where})")
        for name, value in robot.items():
            self.set(name, value)
        if host:
            with self.lock:
                trial = dict(self._host, **host)
                apply_patch(self.params, unflatten(trial))
                self._host = trial
                self._sync_params()
        return self.params

    def save(self) -> None:
        """Write the robot's RAM values (and calibration) to its EEPROM."""
        if self.client is None or not self.connected:
            raise NotConnected("no robot is connected")
        self.client.save()

    # ---- gains as a text file ------------------------------------------------------------
    def export_gains(self) -> str:
        client = self.client
        if client is None:
            raise NotConnected("no robot is connected")
        return gains_text(client)

    def restore_gains(self, text: str) -> dict[str, str]:
        """Write every value of an exported file: refused whole if any line is bad, and
        written whole or not at all (one transaction: no re-arm/cut-off conflict halfway,
        one round trip on a clean line)."""
        client = self.client
        if client is None or not self.connected:
            raise NotConnected("no robot is connected")
        wanted = parse_gains(text, client.values)
        todo = {n: v for n, v in wanted.items() if client.values[n].text != v}
        if not todo:
            return {}
        try:
            results = client.write_many({n: value_for(n, v) for n, v in todo.items()})
        except RobotTimeout:
            raise RobotWriteError("gains", "timeout", "the robot did not answer; nothing is "
                                  "shown as applied") from None
        except RobotError as exc:
            raise RobotWriteError("gains", "link", f"gains: {exc}") from None
        with self.lock:
            self._sync_params()
        refused = [r for r in results.values() if not r.ok and r.reason != "aborted"]
        if refused:
            r = refused[0]
            raise RobotWriteError(r.name, r.reason, f"the robot refused {r.name} = "
                                  f"{todo[r.name]} ({r.reason}); nothing was written",
                                  r.lo, r.hi, r.unit, r.value)
        return {n: r.value for n, r in results.items()}

    def passthrough_stats(self) -> dict[str, float]:
        with self.lock:
            st = self._pass
            cyc = np.array(st.cycle_s) * 1000 if st.cycle_s else np.zeros(1)
            return {"raw_frames": st.raw, "commands": st.commands,
                    "watchdog_trips": st.watchdog_trips,
                    "cycle_ms_median": float(np.median(cyc)),
                    "cycle_ms_p99": float(np.percentile(cyc, 99))}

    def status(self) -> dict[str, Any]:
        client = self.client
        ready = client.ready if client is not None else None
        st = self.session.state()
        return {
            "connected": self.connected, "link": self.link_state, "status": self.status_text(),
            "url": self.url, "mode": self.mode, "last_error": self.last_error,
            "link_losses": self.link_losses, "reconnects": self.reconnects,
            "events": list(self.events)[-10:],
            "firmware": ready.firmware if ready else None,
            "schema": ready.schema if ready else None,
            "schema_matches": client.schema_matches if client is not None else None,
            "boot_id": client.boot_id if client is not None else None,
            "values": self.robot_values(),
            "client": dict(client.stats.__dict__) if client is not None else {},
            # the robot's own loop from its last heartbeat: hz, over (periods skipped),
            # late (host silences over half the watchdog), dirty (unsaved values)
            "robot_loop": dict(client.health) if client is not None else {},
            "loop_text": self.loop_text(),
            "passthrough": self.passthrough_stats(),
            "state": {"t_s": st.t_s, "lean_est_deg": st.lean_est_deg,
                      "wheel_speed_rad_s": st.wheel_speed_rad_s, "pwm_duty": st.pwm_duty,
                      "armed": st.armed, "status": st.status},
            "lab_url": f"/lab/?session={self.id}",
        }

    # ---- listeners and the panel's status lines -------------------------------------------
    def _on_robot_event(self, ev: proto.Event) -> None:
        """The robot's warnings, into the link's history (the panel shows the last ones)."""
        if ev.what == "LATE":
            gap = ev.args[0] if ev.args else "?"
            self._log(f"the robot waited {gap} ms for the host: over half its watchdog time")
        elif ev.what in ("WDT", "DISARM", "EEPROM"):
            self._log(f"robot event {ev.what} {' '.join(ev.args)}".rstrip())
        self._refresh_views()

    def _log(self, text: str) -> None:
        self.events.append(f"{time.strftime('%H:%M:%S')} {text}")

    def loop_text(self) -> str:
        """The robot's own loop from its last heartbeat, and its last warning, in words."""
        client = self.client
        health = dict(client.health) if client is not None else {}
        if not health:
            return ""
        text = (f"robot loop {health.get('hz', '?')} Hz, {health.get('over', 0)} periods overrun, "
                f"{health.get('late', 0)} host silences over half the watchdog"
                + (", unsaved changes" if health.get("dirty") else ""))
        warnings = [e for e in self.events if "watchdog" in e or "robot event" in e or "disarmed" in e]
        return text + (f"; last warning: {warnings[-1]}" if warnings else "")

    def watch_status(self, update: Callable[[], None]) -> Callable[[], None]:
        """Call ``update`` when the link changes; returns the call that stops it (a display
        makes that call when it closes). A watcher that raises is dropped."""
        with self.lock:
            self._status_views = [*self._status_views, update]

        def unwatch() -> None:
            with self.lock:
                self._status_views = [u for u in self._status_views if u is not update]
        return unwatch

    def _status_changed(self) -> None:
        self._refresh_views()
        if self._sink is not None:
            self._sink.adopt()

    def _refresh_views(self) -> None:
        failed = []
        for update in self._status_views:
            try:
                update()
            except Exception:
                failed.append(update)
        if failed:
            with self.lock:
                self._status_views = [u for u in self._status_views if u not in failed]


class _PassStats:
    def __init__(self) -> None:
        self.raw = 0
        self.commands = 0
        self.watchdog_trips = 0
        self.tripped = False
        self.cycle_s: deque[float] = deque(maxlen=4000)
