"""The real robot as a session: the same display interface as ``app.runtime.session.Session``.

While connected it is attached to the registry under the id ``robot``, so an operator's
``/lab/?session=robot`` shows the real robot in the same 3D view, plots and panel.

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

A real robot has no true lean to show: the displays get the estimate (the robot's own in
tune mode, the server brain's in passthrough). It cannot be pushed, paused or slowed from
here. Every change needs the operator.
"""

from __future__ import annotations

import math
import re
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Any

import numpy as np

from app.core.params import LabParams, ParamError, apply_patch, fields, flatten, unflatten
from app.core.row import FIELDS, NAN, Row
from app.core.simbike import brain_config
from app.robot import protocol as proto
from app.robot.client import RobotClient, RobotError, RobotTimeout
from app.robot.table import FIRMWARE_RATE_HZ, robot_fields
from app.runtime.session import HISTORY_S, SessionState
from app.runtime.telemetry import TelemetryRing
from app.web.access import Refused
from control.brain import Brain
from control.calibration import Calibration
from sim.motor import bridge_mode, bridge_switches

ROBOT_ID = "robot"
MODES = ("tune", "pass", "stop")
TEL_HZ = 50
HEARTBEAT_S = 0.25
RETRY_S = 1.0
LAB_FIELDS = {f.name: f for f in fields()}
ROBOT_FIELDS = {f.name: f for f in robot_fields()}
HOST_SECTIONS = ("estimator.", "controller.")  # the server's brain in passthrough
_URL_SOCKET = re.compile(r"^socket://([A-Za-z0-9.\-]+|\[[0-9A-Fa-f:]+\]):(\d{1,5})$")
_URL_DEVICE = re.compile(r"^(/[A-Za-z0-9._\-/]+|COM\d{1,3})$")


class RobotWriteError(ValueError):
    """The robot refused a write (NAK) or never answered it; nothing changed."""

    def __init__(self, name: str, reason: str, message: str, lo: str = "", hi: str = "",
                 unit: str = "", value: str = "") -> None:
        super().__init__(message)
        self.name, self.reason = name, reason
        self.lo, self.hi, self.unit, self.value = lo, hi, unit, value

    def as_dict(self) -> dict[str, str]:
        return {"field": self.name, "msg": str(self), "reason": self.reason, "lo": self.lo,
                "hi": self.hi, "unit": self.unit, "value": self.value}


class NotConnected(RuntimeError):
    """No robot is connected."""


class AlreadyConnected(RuntimeError):
    """A robot is connected (or being reconnected): disconnect it first."""


class LinkFailed(RuntimeError):
    """The port could not be opened, or no robot answered on it."""


def check_url(url: str) -> str:
    """A device path (``/dev/ttyACM0``, ``COM3``) or ``socket://host:port``; else ValueError."""
    url = url.strip() if isinstance(url, str) else ""
    m = _URL_SOCKET.match(url)
    if m:
        if not 1 <= int(m.group(2)) <= 65535:
            raise ValueError(f"{url!r}: the TCP port must be 1 to 65535")
        return url
    if _URL_DEVICE.match(url) and ".." not in url:
        return url
    raise ValueError(f"{url!r} is not a serial device path (e.g. /dev/ttyACM0) or a "
                     "socket://host:port URL")


def list_ports() -> list[dict[str, str]]:
    """The serial ports this machine has (pyserial's list)."""
    from serial.tools import list_ports as lp

    return [{"device": p.device, "description": p.description or "", "hwid": p.hwid or ""}
            for p in sorted(lp.comports(), key=lambda p: p.device)]


def _value_for(name: str, text: str) -> Any:
    """The robot's text as the schema's type."""
    info = ROBOT_FIELDS.get(name)
    if info is not None and info.kind == "choice":
        return text
    num = proto.parse_num(text)
    if num is None:
        return text
    if info is not None and info.kind == "int":
        return int(num)
    return num


def _wire(value: Any) -> str:
    if isinstance(value, bool):
        return "1" if value else "0"
    if isinstance(value, int | float):
        return proto.fmt_num(value)
    return str(value)


class RobotSession:
    """One real robot over a serial link, shown and tuned like a simulated session."""

    def __init__(self, registry, *, timeout_s: float = 0.3, retries: int = 3,
                 ready_timeout_s: float = 3.0) -> None:
        self.registry = registry
        self.id = ROBOT_ID
        self.lock = threading.RLock()
        self.base_params: LabParams = registry.base_params
        self.params: LabParams = self.base_params
        self.params_version = 0
        self.listeners: list[Callable[[Any], None]] = []
        self.open_to_students = False
        self.locked: frozenset[str] = frozenset()
        self.challenge = ""
        self.paused = False
        self.speed = 1.0
        self.steps = 0
        self.created_at = self.last_seen = time.monotonic()
        self.calibration = Calibration(source="robot")
        self.telemetry = TelemetryRing(FIELDS, int(HISTORY_S * FIRMWARE_RATE_HZ))
        self.timeout_s, self.retries, self.ready_timeout_s = timeout_s, retries, ready_timeout_s

        self.client: RobotClient | None = None
        self.url: str | None = None
        self.mode = "tune"  # the mode the operator chose
        self.link = "disconnected"  # disconnected | connecting | connected | lost
        self.last_error = ""
        self.link_losses = 0
        self.reconnects = 0
        self.events: deque[str] = deque(maxlen=50)  # the link's history, for the status
        self._host: dict[str, Any] = {}  # passthrough: estimator/controller for our brain
        self.brain: Brain | None = None
        self._stop = threading.Event()
        self._supervisor: threading.Thread | None = None
        self._connect_lock = threading.Lock()
        self._status_views: list[tuple[Any, Callable[[], None]]] = []
        self._reset_display()

    # ---- the link ----------------------------------------------------------------------
    @property
    def connected(self) -> bool:
        return self.link == "connected" and self.client is not None

    def status_text(self) -> str:
        if self.link == "connected":
            return f"connected ({self.mode}) to {self.url}"
        if self.link == "connecting":
            return f"connecting to {self.url}…"
        if self.link == "lost":
            why = f": {self.last_error}" if self.last_error else ""
            return f"link lost, retrying… ({self.url}{why})"
        return "not connected" + (f" (last error: {self.last_error})" if self.last_error else "")

    def connect(self, url: str, mode: str = "tune") -> None:
        """Open ``url``, wait for READY, read every value back; LinkFailed if it cannot."""
        url = check_url(url)
        if mode not in MODES:
            raise ValueError(f"mode must be one of {', '.join(MODES)}")
        with self._connect_lock:
            if self.link != "disconnected":  # a second port would drop this one: refuse
                raise AlreadyConnected(f"already {self.status_text()}: disconnect first")
            self._shutdown(restore_tune=True)
            self.url, self.mode = url, mode
            with self.lock:
                self._reset_display()
            self.link = "connecting"
            self._status_changed()
            try:
                client = self._open(url)
                self._install(client)
            except RobotError as exc:
                self._drop_client()
                self.link, self.last_error = "disconnected", str(exc)
                self._status_changed()
                raise LinkFailed(str(exc)) from None
            self._stop.clear()
            self._supervisor = threading.Thread(target=self._supervise, name="robot-link",
                                                daemon=True)
            self._supervisor.start()
            self.registry.attach(self)

    def disconnect(self) -> None:
        """Close the link (a robot in passthrough goes back to its own controller)."""
        with self._connect_lock:
            self._shutdown(restore_tune=True)
            self.registry.detach(self.id)
            self.link = "disconnected"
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
            if restore_tune and self.link == "connected":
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
        with self.lock:  # robot time goes on across a reconnection
            self._tel = self._raw = None
            self._last_cycle = None
        self._enter_mode(self.mode)
        with self.lock:
            self._sync_params()
        if reconnect:
            self.reconnects += 1
        self.link, self.last_error = "connected", ""
        self._log(self.status_text())
        self._status_changed()

    def _supervise(self) -> None:
        while not self._stop.wait(HEARTBEAT_S if self.link == "connected" else RETRY_S):
            client = self.client
            if self.link == "connected" and client is not None:
                try:
                    client.heartbeat()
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
        self.link, self.last_error = "lost", reason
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

    def set_mode(self, mode: str, operator: bool = True) -> str:
        """tune: the robot's own controller; pass: the server's brain; stop: the wheel stops."""
        self._check(operator)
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
        self._tel: proto.Telemetry | None = None
        self._raw: proto.RawFrame | None = None
        self._t_s = 0.0
        self._last_cycle: int | None = None
        self._wheel_angle = 0.0
        self._pass = _PassStats()
        self.telemetry.clear()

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
            self.steps += 1
            self.telemetry.append(Row(
                t_s=self._t_s, lean_deg=NAN, lean_est_deg=tel.lean_deg, gravity_lean_deg=NAN,
                lean_rate_deg_s=tel.lean_rate_dps, wheel_speed_rad_s=tel.wheel_speed_rad_s,
                wheel_speed_est_rad_s=tel.wheel_speed_rad_s, wheel_angle_rad=self._wheel_angle,
                pwm_duty=tel.pwm, in1=tel.in1, in2=tel.in2, motor_current_a=NAN,
                motor_torque_nm=tel.torque_nm, torque_demand_nm=tel.torque_nm,
                current_limited=0, push_force_n=NAN, armed=int(tel.armed), fallen=0,
                watchdog=0).values())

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
            tripped = bool(raw.flags & 2)
            if tripped and not st.tripped:
                st.watchdog_trips += 1
            st.tripped = tripped
            self._raw = raw
            self._wheel_angle += brain.wheel_speed_rad_s * dt
            self.steps += 1
            self.telemetry.append(Row(
                t_s=self._t_s, lean_deg=NAN, lean_est_deg=math.degrees(brain.lean_rad),
                gravity_lean_deg=math.degrees(brain.gravity_lean_rad),
                lean_rate_deg_s=math.degrees(brain.lean_rate_rad_s),
                wheel_speed_rad_s=brain.wheel_speed_rad_s,
                wheel_speed_est_rad_s=brain.wheel_speed_rad_s, wheel_angle_rad=self._wheel_angle,
                pwm_duty=raw.pwm, in1=raw.in1, in2=raw.in2, motor_current_a=NAN,
                motor_torque_nm=brain.torque_demand_nm, torque_demand_nm=brain.torque_demand_nm,
                current_limited=0, push_force_n=NAN, armed=int(raw.flags & 1), fallen=0,
                watchdog=int(bool(raw.flags & 2))).values())

    # ---- parameters ----------------------------------------------------------------------
    def _sync_params(self) -> None:
        """``params``: the lab's defaults, the robot's echoed values, our brain's settings."""
        client = self.client
        flat = {}
        if client is not None:
            flat = {n: _value_for(n, pv.text) for n, pv in client.values.items()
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
        if new != self.params:
            self.params = new
            self.params_version += 1
        if self.brain is not None:
            self.brain.configure(brain_config(self.params, self.calibration))
        self._notify()

    def robot_values(self) -> dict[str, dict[str, str]]:
        client = self.client
        if client is None:
            return {}
        return {n: {"value": pv.text, "lo": pv.lo, "hi": pv.hi, "unit": pv.unit}
                for n, pv in client.values.items()}

    def set(self, name: str, value: Any, operator: bool = True) -> str:
        """Write one robot value; returns the value it echoed, or raises RobotWriteError."""
        self._check(operator)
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
            msg = f"the robot refused {name} = {_wire(value)}: {why}"
            if bounds:
                msg += f" ({bounds})"
            if result.value:
                msg += f"; in force: {result.value}"
            raise RobotWriteError(name, result.reason, msg, result.lo, result.hi, result.unit,
                                  result.value)
        return result.value

    def update_params(self, patch: dict[str, Any], operator: bool = True) -> LabParams:
        """The panel's and the API's parameter change: robot writes (ACKed), or our brain's."""
        self._check(operator)
        if not isinstance(patch, dict):
            raise ParamError([{"field": "", "msg": "a parameter update must be an object"}])
        apply_patch(self.params, patch)  # the schema's bounds first: bad input sends nothing
        flat = flatten(patch)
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

    def replace_params(self, params: LabParams, operator: bool = True) -> LabParams:
        current = flatten(self.params.model_dump())
        changed = {k: v for k, v in flatten(params.model_dump()).items() if current.get(k) != v}
        return self.update_params(unflatten(changed), operator)

    def save(self, operator: bool = True) -> None:
        """Write the robot's RAM values (and calibration) to its EEPROM."""
        self._check(operator)
        if self.client is None or not self.connected:
            raise NotConnected("no robot is connected")
        self.client.save()

    # ---- gains as a text file ------------------------------------------------------------
    def export_gains(self) -> str:
        client = self.client
        if client is None:
            raise NotConnected("no robot is connected")
        ready = client.ready
        lines = ["# Bike Lab robot parameters: NAME = VALUE (restore with POST /api/robot/gains)",
                 f"# firmware {ready.firmware if ready else '?'}, "
                 f"schema {ready.schema if ready else '?'}"]
        for f in robot_fields():
            pv = client.values.get(f.name)
            if pv is None:
                continue
            rng = f"{pv.lo} to {pv.hi}" if f.kind != "choice" else pv.unit.replace("|", ", ")
            unit = "" if f.kind == "choice" or pv.unit == "-" else f" {pv.unit}"
            lines.append(f"{f.name} = {pv.text}  # {rng}{unit}")
        return "\n".join(lines) + "\n"

    def restore_gains(self, text: str, operator: bool = True) -> dict[str, str]:
        """Write every value of an exported file: refused whole if any line is bad."""
        self._check(operator)
        client = self.client
        if client is None or not self.connected:
            raise NotConnected("no robot is connected")
        wanted = parse_gains(text, client.values)
        todo = {n: v for n, v in wanted.items() if client.values[n].text != v}
        written: dict[str, str] = {}
        last: RobotWriteError | None = None
        for _ in range(2):  # a conflict (re-arm vs cut-off) resolves on the second pass
            left = {}
            for name, value in todo.items():
                try:
                    written[name] = self.set(name, _value_for(name, value))
                except RobotWriteError as exc:
                    if exc.reason != "conflict":
                        raise
                    left[name], last = value, exc
            todo = left
            if not todo:
                return written
        assert last is not None
        raise last

    # ---- what the other UIs call (a real robot does less) ---------------------------------
    def _check(self, operator: bool) -> None:
        if not operator:
            raise Refused("the real robot is the operator's: only the operator can change it")

    def push(self, impulse_ns: float, height_m: float | None = None) -> None:
        raise ValueError("a real robot cannot be pushed from here: give it a nudge by hand")

    def reset(self, lean_deg: float = 0.0, operator: bool = True) -> None:
        self._check(operator)
        raise ValueError("a real robot cannot be stood up from here: stand it up by hand "
                         "(or use the robot's mode: stop, then tune)")

    def pause(self, operator: bool = True) -> None:
        self._check(operator)
        raise ValueError("a real robot runs in real time: it cannot be paused")

    def resume(self, operator: bool = True) -> None:
        self.pause(operator)

    def single_step(self, periods: int = 1, operator: bool = True) -> None:
        self.pause(operator)

    def set_speed(self, speed: float, operator: bool = True) -> None:
        self._check(operator)
        if speed != 1.0:
            raise ValueError("a real robot runs in real time: its speed is 1×")

    def apply_calibration(self, calibration: Calibration, operator: bool = True) -> None:
        self._check(operator)
        raise ValueError("the robot calibrates itself (CAL over serial); nothing was changed")

    def tick(self, tick_s: float) -> int:
        self.last_seen = time.monotonic()
        return 0

    # ---- what displays read ----------------------------------------------------------------
    def state(self) -> SessionState:
        with self.lock:
            p = self.params
            tel, raw, brain = self._tel, self._raw, self.brain
            armed = False
            if self.mode == "pass" and raw is not None and brain is not None:
                lean = math.degrees(brain.lean_rad)
                grav = math.degrees(brain.gravity_lean_rad)
                rate = math.degrees(brain.lean_rate_rad_s)
                wheel = brain.wheel_speed_rad_s
                in1, in2, pwm = raw.in1, raw.in2, raw.pwm
                torque = brain.torque_demand_nm
                armed = bool(raw.flags & 1) and not raw.flags & 2
            elif tel is not None:
                lean = grav = tel.lean_deg
                rate, wheel = tel.lean_rate_dps, tel.wheel_speed_rad_s
                in1, in2, pwm, torque, armed = tel.in1, tel.in2, tel.pwm, tel.torque_nm, tel.armed
            else:
                lean = grav = rate = wheel = torque = 0.0
                in1 = in2 = pwm = 0
            return SessionState(
                session_id=self.id, t_s=self._t_s, lean_deg=lean, lean_est_deg=lean,
                gravity_lean_deg=grav, lean_rate_deg_s=rate, wheel_speed_rad_s=wheel,
                wheel_speed_est_rad_s=wheel, wheel_angle_rad=self._wheel_angle,
                wheel_no_load_speed_rad_s=p.motor.no_load_speed_rad_s, pwm_duty=pwm,
                in1=in1, in2=in2, bridge=bridge_mode(in1, in2, pwm),
                switches=bridge_switches(in1, in2, pwm), motor_current_a=0.0,
                motor_torque_nm=torque, torque_demand_nm=torque, current_limited=False,
                push_force_n=0.0, fallen=False, armed=armed, paused=False, speed=1.0,
                status=self._display_status(armed), controller=p.controller.kind,
                estimator=p.estimator.kind, params_version=self.params_version)

    def _display_status(self, armed: bool) -> str:
        link = self.status_text()
        if self.link != "connected":
            return f"motor cut: real robot, {link}" if self.mode == "pass" else \
                f"real robot, {link}"
        if self.mode == "stop":
            return f"motor cut: stopped (real robot, {link})"
        if not armed:
            why = "watchdog" if self._raw is not None and self._raw.flags & 2 else \
                "tilted past the cutoff"
            return f"motor cut: {why} (real robot, {link})"
        who = "the server's brain" if self.mode == "pass" else "its own controller"
        return f"balancing: real robot on {who}, {link}"

    def history(self, seconds: float = HISTORY_S, max_rows: int | None = None) -> np.ndarray:
        with self.lock:
            return self.telemetry.last_seconds(seconds, max_rows=max_rows)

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
        st = self.state()
        return {
            "connected": self.connected, "link": self.link, "status": self.status_text(),
            "url": self.url, "mode": self.mode, "last_error": self.last_error,
            "link_losses": self.link_losses, "reconnects": self.reconnects,
            "events": list(self.events)[-10:],
            "firmware": ready.firmware if ready else None,
            "schema": ready.schema if ready else None,
            "schema_matches": client.schema_matches if client is not None else None,
            "boot_id": client.boot_id if client is not None else None,
            "values": self.robot_values(),
            "client": dict(client.stats.__dict__) if client is not None else {},
            "passthrough": self.passthrough_stats(),
            "state": {"t_s": st.t_s, "lean_est_deg": st.lean_est_deg,
                      "wheel_speed_rad_s": st.wheel_speed_rad_s, "pwm_duty": st.pwm_duty,
                      "armed": st.armed, "status": st.status},
            "lab_url": f"/lab/?session={self.id}",
        }

    # ---- listeners and the panel's status lines -------------------------------------------
    def _log(self, text: str) -> None:
        self.events.append(f"{time.strftime('%H:%M:%S')} {text}")

    def _notify(self) -> None:
        for fn in list(self.listeners):
            try:
                fn(self)
            except Exception:  # a broken display must never stop the robot
                pass

    def watch_status(self, client: Any, update: Callable[[], None]) -> None:
        """Call ``update`` when the link changes, while ``client`` (a viser client) is here."""
        self._status_views.append((client, update))

    def _status_changed(self) -> None:
        self._refresh_views()
        self._notify()

    def _refresh_views(self) -> None:
        keep = []
        for client, update in list(self._status_views):
            server = getattr(client, "_viser_server", None)
            if server is not None and client.client_id not in server.get_clients():
                continue
            try:
                update()
                keep.append((client, update))
            except Exception:
                pass
        self._status_views = keep


class _PassStats:
    def __init__(self) -> None:
        self.raw = 0
        self.commands = 0
        self.watchdog_trips = 0
        self.tripped = False
        self.cycle_s: deque[float] = deque(maxlen=4000)


def parse_gains(text: str, values: dict) -> dict[str, str]:
    """``NAME = VALUE`` lines (``#`` comments) checked against the robot's bounds."""
    if not isinstance(text, str) or len(text) > 20000:
        raise ValueError("the gains file must be text of at most 20000 characters")
    out: dict[str, str] = {}
    errors = []
    for i, line in enumerate(text.splitlines(), 1):
        body = line.split("#", 1)[0].strip()
        if not body:
            continue
        name, sep, value = (s.strip() for s in body.partition("="))
        if not sep or not name or not value or " " in value:
            errors.append(f"line {i}: expected NAME = VALUE")
            continue
        pv = values.get(name)
        if pv is None:
            errors.append(f"line {i}: {name} is not a parameter the robot holds")
            continue
        if ROBOT_FIELDS[name].kind == "choice":
            if value not in pv.unit.split("|"):
                errors.append(f"line {i}: {name} must be one of {pv.unit.replace('|', ', ')}")
                continue
        else:
            num, lo, hi = proto.parse_num(value), proto.parse_num(pv.lo), proto.parse_num(pv.hi)
            if num is None:
                errors.append(f"line {i}: {name}: {value!r} is not a number")
                continue
            if lo is not None and hi is not None and not lo <= num <= hi:
                errors.append(f"line {i}: {name} = {value} is outside {pv.lo} to {pv.hi}")
                continue
            if ROBOT_FIELDS[name].kind == "int" and num != int(num):
                errors.append(f"line {i}: {name} must be a whole number")
                continue
        out[name] = value
    if errors:
        raise ValueError("nothing was written: " + "; ".join(errors))
    if not out:
        raise ValueError("nothing was written: the file holds no NAME = VALUE line")
    return out
