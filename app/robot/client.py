"""The host side of the robot's serial protocol, over pyserial.

``serial_for_url`` takes a device path (a real robot, or fakebot's pseudo-terminal) or
``socket://HOST:PORT`` (fakebot on TCP).

What it guarantees (docs/protocol.md):
- ``connect()`` waits for READY (asking with HELLO if the robot did not reset on open),
  then reads every value back with LIST; nothing is trusted before that.
- Every request carries a sequence number and has a timeout; a request that times out is
  sent again (same number: every request is idempotent) up to ``retries`` times.
- A reply whose number is not the one awaited is stale or a duplicate, and is dropped
  (counted in ``stats.stale``).
- A write is shown as applied only after its ACK, and ``values`` then holds the value the
  robot echoed, not the one asked for. A NAK leaves ``values`` at the robot's value.
- A boot id that changes (heartbeat replies, READY) means the robot reset: ``values`` are
  read again.

One reader thread parses the port; unsolicited frames (TEL, RAW, EVT, READY) go to
bounded queues and optional callbacks.
"""

from __future__ import annotations

import collections
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import serial

from app.robot import protocol as proto
from app.robot.table import robot_fields, schema_id


class RobotError(Exception):
    """The robot did not answer, or answered with something that makes no sense."""


class RobotTimeout(RobotError):
    """No answer after every retry."""


@dataclass(frozen=True)
class ParamValue:
    """One value as the robot reported it, with its bounds."""

    name: str
    text: str
    lo: str
    hi: str
    unit: str

    @property
    def value(self) -> float | str:
        num = proto.parse_num(self.text)
        return self.text if num is None else num


@dataclass(frozen=True)
class WriteResult:
    """What the robot said to a write: ``ok`` and the value in force, or the refusal."""

    name: str
    ok: bool
    value: str  # the value in force after the write (echoed, or the NAK's current)
    reason: str = ""
    lo: str = ""
    hi: str = ""
    unit: str = ""


@dataclass
class ClientStats:
    sent: int = 0
    retries: int = 0
    timeouts: int = 0
    stale: int = 0
    resets_seen: int = 0


@dataclass
class _Pending:
    seq: int
    verbs: frozenset[str]
    multi: bool  # LIST: collect PAR lines until END
    lines: list[proto.Message] = field(default_factory=list)
    done: threading.Event = field(default_factory=threading.Event)
    result: proto.Message | None = None


class RobotClient:
    """A connection to one robot (real or fakebot)."""

    def __init__(
        self, url: str, *, timeout_s: float = 0.3, retries: int = 3, ready_timeout_s: float = 3.0,
        baud: int = proto.BAUD,
    ) -> None:
        self.url = url
        self.timeout_s = timeout_s
        self.retries = retries
        self.ready_timeout_s = ready_timeout_s
        self.baud = baud
        self.stats = ClientStats()
        self.values: dict[str, ParamValue] = {}
        self.ready: proto.Ready | None = None
        self.boot_id: int | None = None
        self.telemetry: collections.deque[proto.Telemetry] = collections.deque(maxlen=2000)
        self.raw: collections.deque[proto.RawFrame] = collections.deque(maxlen=2000)
        self.events: collections.deque[proto.Event] = collections.deque(maxlen=200)
        self.on_raw: Callable[[proto.RawFrame], None] | None = None
        self.on_telemetry: Callable[[proto.Telemetry], None] | None = None
        self.parser = proto.LineParser()
        self._port: serial.SerialBase | None = None
        self._seq = 0
        self._lock = threading.Lock()  # one request in flight
        self._pending: _Pending | None = None
        self._pending_lock = threading.Lock()
        self._ready_event = threading.Event()
        self._reader: threading.Thread | None = None
        self._closing = threading.Event()
        self._write_lock = threading.Lock()
        self.reset_detected = threading.Event()

    # --- connection -----------------------------------------------------------------------

    def open(self) -> None:
        try:
            self._port = serial.serial_for_url(self.url, baudrate=self.baud, timeout=0.02)
        except (serial.SerialException, ValueError, OSError) as exc:
            raise RobotError(f"cannot open {self.url}: {exc}") from None
        self._reader = threading.Thread(target=self._read_loop, name="robot-reader", daemon=True)
        self._reader.start()

    def connect(self) -> proto.Ready:
        """Open the port, wait for READY, read every value back. Returns the banner."""
        if self._port is None:
            self.open()
        deadline = time.monotonic() + self.ready_timeout_s
        ready = None
        # A board that resets on open sends READY by itself; one that does not is asked.
        if self._ready_event.wait(min(0.5, self.ready_timeout_s)):
            ready = self.ready
        while ready is None and time.monotonic() < deadline:
            try:
                reply = self._request("HELLO", (), frozenset({"READY"}), retries=0)
                ready = reply if isinstance(reply, proto.Ready) else None
            except RobotTimeout:
                continue
        if ready is None:
            raise RobotTimeout(f"no READY from {self.url} within {self.ready_timeout_s} s")
        self.ready = ready
        self.boot_id = ready.boot_id
        self.reload()
        return ready

    def close(self) -> None:
        self._closing.set()
        if self._reader:
            self._reader.join(timeout=1)
        if self._port:
            self._port.close()
        self._port = None

    def __enter__(self) -> RobotClient:
        self.connect()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    @property
    def schema_matches(self) -> bool:
        """True when the robot's parameter table is the one this host was built with."""
        return self.ready is not None and self.ready.schema == schema_id(robot_fields())

    # --- requests -------------------------------------------------------------------------

    def _next_seq(self) -> int:
        self._seq = self._seq % 0xFFFF + 1  # 1..65535; 0 is the robot's own
        return self._seq

    def _write(self, data: bytes) -> None:
        if self._port is None:
            raise RobotError("not connected")
        with self._write_lock:
            try:
                self._port.write(data)
            except (serial.SerialException, OSError) as exc:
                raise RobotError(f"write failed: {exc}") from None

    def _request(self, verb: str, args: tuple, expect: frozenset[str], *, multi: bool = False,
                 retries: int | None = None) -> proto.Message | list[proto.Message]:
        retries = self.retries if retries is None else retries
        with self._lock:
            seq = self._next_seq()
            line = proto.encode(verb, seq, *args)
            pending = _Pending(seq, expect | {"NAK"}, multi)
            with self._pending_lock:
                self._pending = pending
            try:
                for attempt in range(retries + 1):
                    if attempt:
                        self.stats.retries += 1
                        with self._pending_lock:
                            pending.lines.clear()
                    self._write(line)
                    self.stats.sent += 1
                    if pending.done.wait(self.timeout_s * (4 if multi else 1)):
                        return pending.lines if multi else pending.result  # type: ignore[return-value]
                self.stats.timeouts += 1
                raise RobotTimeout(f"{verb}: no answer after {retries + 1} tries")
            finally:
                with self._pending_lock:
                    self._pending = None

    def get(self, name: str) -> ParamValue:
        reply = self._request("GET", (name,), frozenset({"VAL"}))
        if isinstance(reply, proto.Nak):
            raise RobotError(f"GET {name}: refused ({reply.reason})")
        assert isinstance(reply, proto.ParamLine)
        pv = ParamValue(reply.name, reply.value, reply.lo, reply.hi, reply.unit)
        self.values[name] = pv
        return pv

    def set(self, name: str, value: float | int | str) -> WriteResult:
        """Write one value; the result holds the value in force, whatever the answer."""
        text = proto.fmt_num(value) if isinstance(value, int | float) else str(value)
        reply = self._request("SET", (name, text), frozenset({"ACK"}))
        if isinstance(reply, proto.Nak):
            old = self.values.get(name)
            if old is not None and reply.current:
                self.values[name] = ParamValue(name, reply.current, old.lo, old.hi, old.unit)
            return WriteResult(name, False, reply.current, reply.reason, reply.lo, reply.hi,
                               reply.unit)
        assert isinstance(reply, proto.Ack)
        if reply.what != name:
            raise RobotError(f"SET {name}: the robot acknowledged {reply.what!r}")
        old = self.values.get(name)
        self.values[name] = ParamValue(name, reply.value, old.lo if old else "",
                                       old.hi if old else "", old.unit if old else "")
        return WriteResult(name, True, reply.value)

    def reload(self) -> dict[str, ParamValue]:
        """Read every value back (LIST)."""
        got, announced = 0, "?"
        for _ in range(self.retries + 1):
            lines = self._request("LIST", (), frozenset({"END"}), multi=True)
            assert isinstance(lines, list)
            # Keyed by name: a duplicated line counts once.
            pars = {m.name: m for m in lines if isinstance(m, proto.ParamLine)}
            end = lines[-1] if lines else None
            got, announced = len(pars), end.count if isinstance(end, proto.End) else "?"
            if isinstance(end, proto.End) and end.count == len(pars):
                self.values = {p.name: ParamValue(p.name, p.value, p.lo, p.hi, p.unit)
                               for p in pars.values()}
                return self.values
            self.stats.retries += 1  # a line was lost: read the whole list again
        raise RobotError(f"LIST: got {got} values, the robot announced {announced}")

    def _simple(self, verb: str, *args: object) -> proto.Ack:
        reply = self._request(verb, args, frozenset({"ACK"}))
        if isinstance(reply, proto.Nak):
            raise RobotError(f"{verb}: refused ({reply.reason})")
        assert isinstance(reply, proto.Ack)
        return reply

    def save(self) -> None:
        self._simple("SAVE")

    def stop(self) -> None:
        self._simple("STOP")

    def mode(self, mode: str) -> str:
        return self._simple("MODE", mode).value

    def telemetry_rate(self, rate_hz: float) -> float:
        """Ask for telemetry at ``rate_hz`` (0 stops it); returns the rate the robot runs."""
        return float(self._simple("TEL", rate_hz).value)

    def heartbeat(self) -> dict[str, str]:
        """HB: the robot's boot id, uptime and mode. A changed boot id re-reads the values."""
        ack = self._simple("HB")
        kv = dict(a.split("=", 1) for a in ack.args if "=" in a)
        boot = int(kv.get("boot", "0"))
        if self.boot_id is not None and boot != self.boot_id:
            self._on_reset(boot)
        return kv

    def calibrate(self, *args: str) -> tuple[str, ...]:
        return self._simple("CAL", *args).args

    def counters(self) -> dict[str, int]:
        reply = self._request("STAT", (), frozenset({"STAT"}))
        if not isinstance(reply, proto.Stat):
            raise RobotError("STAT refused")
        return reply.counters

    def command(self, in1: int, in2: int, pwm: int) -> None:
        """Passthrough: the pins for the next loop (no reply; RAW frames show what is in force)."""
        self._write(proto.encode("C", self._next_seq(), in1, in2, pwm))

    def _on_reset(self, boot: int) -> None:
        self.stats.resets_seen += 1
        self.boot_id = boot
        self.reset_detected.set()
        threading.Thread(target=self._reload_quietly, daemon=True).start()

    def _reload_quietly(self) -> None:
        try:
            self.reload()
        except RobotError:
            pass

    # --- the reader -----------------------------------------------------------------------

    def _read_loop(self) -> None:
        port = self._port
        while not self._closing.is_set() and port is not None:
            try:
                data = port.read(max(1, port.in_waiting))
            except (serial.SerialException, OSError, TypeError, AttributeError):
                if self._closing.is_set():
                    return
                time.sleep(0.05)
                continue
            if not data:
                continue
            for frame in self.parser.feed(data):
                msg = proto.message(frame)
                if msg is not None:
                    self._dispatch(msg)

    def _dispatch(self, msg: proto.Message) -> None:
        if isinstance(msg, proto.RawFrame):
            self.raw.append(msg)
            if self.on_raw:
                self.on_raw(msg)
            return
        if isinstance(msg, proto.Telemetry):
            self.telemetry.append(msg)
            if self.on_telemetry:
                self.on_telemetry(msg)
            return
        if isinstance(msg, proto.Event):
            self.events.append(msg)
            return
        if isinstance(msg, proto.Ready) and msg.seq == 0:
            self.ready = msg
            self._ready_event.set()
            if self.boot_id is not None and msg.boot_id != self.boot_id:
                self._on_reset(msg.boot_id)
            return
        with self._pending_lock:
            p = self._pending
            seq = getattr(msg, "seq", None)
            if p is None or seq != p.seq or p.done.is_set():
                self.stats.stale += 1
                return
            verb = _verb_of(msg)
            if p.multi and isinstance(msg, proto.ParamLine) and msg.listed:
                p.lines.append(msg)
                return
            if verb not in p.verbs:
                self.stats.stale += 1
                return
            if p.multi:
                p.lines.append(msg)
            p.result = msg
            p.done.set()


def _verb_of(msg: proto.Message) -> str:
    return {
        proto.Ready: "READY", proto.Ack: "ACK", proto.Nak: "NAK", proto.End: "END",
        proto.Stat: "STAT",
    }.get(type(msg), "VAL" if isinstance(msg, proto.ParamLine) and not msg.listed else "PAR")
