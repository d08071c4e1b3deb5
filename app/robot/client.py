"""The host side of the robot's serial protocol (docs/protocol.md), over pyserial.

``serial_for_url`` takes a device path (a real robot, or fakebot's pseudo-terminal) or
``socket://HOST:PORT`` (fakebot on TCP). Over 400 lines on purpose: the guarantees below
are one client's, sharing its sequence numbers, retries and reader thread.

What it guarantees:
- ``connect()`` waits for READY, says ``HELLO s 2`` (a robot of another protocol version
  is refused with a clear ``RobotError``), then reads every value back; nothing is
  trusted before that.
- Every request carries a sequence number and has a timeout; a request that times out is
  sent again with the same number up to ``retries`` times. The robot remembers its last
  answers, so a retry is never acted on twice.
- ``reload()`` survives a lossy line: a ``LIST`` whose lines went missing is completed by
  asking for exactly the missing indices (``GET s INDEX``).
- ``write_many()`` writes a set of values atomically (BEGIN, PUT…, COMMIT sent in one
  burst: one round trip on a clean line); nothing changes unless every value is accepted.
- A reply whose number is not one awaited is stale or a duplicate, and is dropped
  (counted in ``stats.stale``).
- A write is shown as applied only after its ACK, and ``values`` then holds the value the
  robot echoed, not the one asked for. A NAK leaves ``values`` at the robot's value.
- A boot id that changes (heartbeat replies, READY) means the robot reset, and a hash of
  the values in force that differs from the host's (heartbeat, ``EVT CHANGED``) means they
  changed without this host: ``values`` are read again.
- ``calibrate()`` waits out a calibration under way (``RUN`` progress) for its result.

One reader thread parses the port; unsolicited frames (TEL, RAW, EVT, READY) go to
bounded queues and optional callbacks. ``health`` holds the robot's loop figures from the
last heartbeat (loop rate, overruns, late host gaps, unsaved changes).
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

CALIBRATION_TIMEOUT_S = 30.0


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
    index: int = -1
    kind: str = ""

    @property
    def value(self) -> float | str:
        num = proto.parse_num(self.text)
        return self.text if num is None else num

    def as_float(self) -> float:
        """The value as the robot holds it (a choice as its index), for the values hash."""
        if self.kind == "choice":
            return float(self.unit.split("|").index(self.text))
        return proto.quantize(float(self.text)) if self.kind == "float" else float(self.text)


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
    rerequested: int = 0  # LIST items asked for again by index
    changes_seen: int = 0  # values changed without this host (hash, EVT CHANGED)


@dataclass
class _Pending:
    seq: int
    verbs: frozenset[str]
    multi: bool  # LIST: collect PAR lines until END
    lines: list[proto.Message] = field(default_factory=list)
    done: threading.Event = field(default_factory=threading.Event)
    result: proto.Message | None = None
    progress: proto.Progress | None = None
    heard: float = 0.0  # when a line of this request last arrived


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
        self.values_hash = ""  # of ``values``, as the robot computes it
        self.ready: proto.Ready | None = None
        self.boot_id: int | None = None
        self.health: dict[str, int] = {}
        self.telemetry: collections.deque[proto.Telemetry] = collections.deque(maxlen=2000)
        self.raw: collections.deque[proto.RawFrame] = collections.deque(maxlen=2000)
        self.events: collections.deque[proto.Event] = collections.deque(maxlen=200)
        self.on_raw: Callable[[proto.RawFrame], None] | None = None
        self.on_telemetry: Callable[[proto.Telemetry], None] | None = None
        self.on_event: Callable[[proto.Event], None] | None = None
        self.parser = proto.LineParser()
        self._port: serial.SerialBase | None = None
        self._seq = 0
        self._lock = threading.RLock()  # one exchange at a time
        self._pending: dict[int, _Pending] = {}
        self._pending_lock = threading.Lock()
        self._ready_event = threading.Event()
        self._reader: threading.Thread | None = None
        self._closing = threading.Event()
        self._write_lock = threading.Lock()
        self._reloading = threading.Lock()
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
        """Open the port, wait for READY, say HELLO, read every value back. Returns the
        banner."""
        if self._port is None:
            self.open()
        # A board that resets on open sends READY by itself; either way it is greeted.
        if self._ready_event.wait(min(0.5, self.ready_timeout_s)) and self.ready is not None:
            self._check_version(self.ready)
        ready = self.hello(self.ready_timeout_s)
        self.reload()
        return ready

    def hello(self, timeout_s: float | None = None) -> proto.Ready:
        """``HELLO s 2`` until the robot answers READY (it refuses every other request
        before it). A changed boot id counts as a reset."""
        deadline = time.monotonic() + (self.ready_timeout_s if timeout_s is None else timeout_s)
        while True:
            try:
                reply = self._request("HELLO", (proto.PROTOCOL_VERSION,), frozenset({"READY"}),
                                      retries=0, greet=False)
            except RobotTimeout:
                if time.monotonic() >= deadline:
                    raise RobotTimeout(f"no READY from {self.url} within "
                                       f"{timeout_s or self.ready_timeout_s:g} s") from None
                continue
            if isinstance(reply, proto.Nak):
                raise RobotError(
                    f"the robot at {self.url} speaks protocol {reply.lo or '?'} and this host "
                    f"speaks {proto.PROTOCOL_VERSION}: update the firmware or the host")
            assert isinstance(reply, proto.Ready)
            self._check_version(reply)
            previous = self.boot_id
            self.ready, self.boot_id = reply, reply.boot_id
            if previous is not None and reply.boot_id != previous:
                self._on_reset(reply.boot_id)
            return reply

    def _check_version(self, ready: proto.Ready) -> None:
        if ready.protocol != proto.PROTOCOL_VERSION:
            raise RobotError(
                f"the robot at {self.url} (firmware {ready.firmware}) speaks protocol "
                f"{ready.protocol} and this host speaks {proto.PROTOCOL_VERSION}: update the "
                "firmware or the host")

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

    def _open_pending(self, seq: int, expect: frozenset[str], multi: bool = False) -> _Pending:
        p = _Pending(seq, expect | {"NAK"}, multi)
        with self._pending_lock:
            self._pending[seq] = p
        return p

    def _close_pending(self, *seqs: int) -> None:
        with self._pending_lock:
            for s in seqs:
                self._pending.pop(s, None)

    def _request(self, verb: str, args: tuple, expect: frozenset[str], *, multi: bool = False,
                 retries: int | None = None, greet: bool = True,
                 ) -> proto.Message | list[proto.Message]:
        """One request, retried with the same number; a robot that has forgotten the HELLO
        (it reset silently) is greeted again and asked once more."""
        reply = self._exchange(verb, args, expect, multi, retries)
        if greet and isinstance(reply, proto.Nak) and reply.reason == "version":
            self.hello()
            reply = self._exchange(verb, args, expect, multi, retries)
        return reply

    def _exchange(self, verb: str, args: tuple, expect: frozenset[str], multi: bool,
                  retries: int | None) -> proto.Message | list[proto.Message]:
        retries = self.retries if retries is None else retries
        with self._lock:
            seq = self._next_seq()
            line = proto.encode(verb, seq, *args)
            pending = self._open_pending(seq, expect, multi)
            try:
                for attempt in range(retries + 1):
                    if attempt:
                        self.stats.retries += 1
                    self._write(line)
                    self.stats.sent += 1
                    if self._wait(pending, self.timeout_s * (4 if multi else 1)):
                        return pending.lines if multi else pending.result  # type: ignore[return-value]
                    if multi and pending.lines:
                        return pending.lines  # END lost: the caller completes the list
                self.stats.timeouts += 1
                raise RobotTimeout(f"{verb}: no answer after {retries + 1} tries")
            finally:
                self._close_pending(seq)

    def _wait(self, p: _Pending, timeout_s: float) -> bool:
        """Wait for the answer; lines of it still arriving (LIST items, RUN progress) keep
        the wait open."""
        start = time.monotonic()
        while not p.done.wait(min(timeout_s, 0.05)):
            last = max(start, p.heard)
            if time.monotonic() - last > timeout_s:
                return False
        return True

    def get(self, name: str | int) -> ParamValue:
        """One value, by name or by index."""
        reply = self._request("GET", (str(name),), frozenset({"VAL"}))
        if isinstance(reply, proto.Nak):
            raise RobotError(f"GET {name}: refused ({reply.reason})")
        assert isinstance(reply, proto.ParamLine)
        pv = _param_value(reply)
        self.values[pv.name] = pv
        return pv

    def set(self, name: str, value: float | int | str) -> WriteResult:
        """Write one value; the result holds the value in force, whatever the answer."""
        text = proto.fmt_num(value) if isinstance(value, int | float) else str(value)
        reply = self._request("SET", (name, text), frozenset({"ACK"}))
        if isinstance(reply, proto.Nak):
            old = self.values.get(name)
            if old is not None and reply.current:
                self.values[name] = _with_text(old, reply.current)
            return WriteResult(name, False, reply.current, reply.reason, reply.lo, reply.hi,
                               reply.unit)
        assert isinstance(reply, proto.Ack)
        if reply.what != name:
            raise RobotError(f"SET {name}: the robot acknowledged {reply.what!r}")
        old = self.values.get(name)
        self.values[name] = _with_text(old, reply.value) if old else \
            ParamValue(name, reply.value, "", "", "")
        self._rehash()
        return WriteResult(name, True, reply.value)

    def write_many(self, wanted: dict[str, float | int | str]) -> dict[str, WriteResult]:
        """Write every value of ``wanted`` at once, or none: BEGIN, a PUT for each, COMMIT,
        sent in one burst; lost lines are sent again (the robot answers a repeat from its
        memory). Results per name; if any is refused, nothing was applied (the others are
        reported ``ok`` but ``reason='aborted'``)."""
        if not wanted:
            return {}
        texts = {n: proto.fmt_num(v) if isinstance(v, int | float) else str(v)
                 for n, v in wanted.items()}
        with self._lock:
            for _ in range(self.retries + 1):
                done = self._transaction(texts)
                if done is not None:
                    return done
                self.stats.retries += 1  # BEGIN came after some PUTs: start again
            raise RobotError("write: the transaction could not be opened")

    def _transaction(self, texts: dict[str, str]) -> dict[str, WriteResult] | None:
        """One try: None if it must start again (its BEGIN reached the robot late)."""
        names = list(texts)
        lines = [("BEGIN", ())] + [("PUT", (n, texts[n])) for n in names] + \
            [("COMMIT", (len(names),))]
        seqs = [self._next_seq() for _ in lines]
        pend = [self._open_pending(s, frozenset({"ACK"})) for s in seqs]
        try:
            # One burst; then the lost BEGIN/PUT lines again; then the COMMIT again (the
            # robot remembers its last COMMIT's answer, and a BEGIN of the open transaction).
            self._send_lines(lines, seqs, range(len(lines)), pend)
            commit = pend[-1].result
            if not (isinstance(commit, proto.Ack) and commit.what == "COMMIT"):
                self._send_lines(lines, seqs, range(len(lines) - 1), pend, rounds=True)
                puts = [p.result for p in pend[1:-1]]
                refused = {n: a for n, a in zip(names, puts, strict=True)
                           if isinstance(a, proto.Nak) and a.reason != "order"}
                if refused:
                    self._request("ABORT", (), frozenset({"ACK"}))
                    return {n: WriteResult(n, False, a.current, a.reason, a.lo, a.hi, a.unit)
                            if n in refused else WriteResult(n, False, self._text(n), "aborted")
                            for n, a in zip(names, puts, strict=True)}
                if pend[-1].done.is_set():  # refused (a PUT was still missing): a new number
                    self._close_pending(seqs[-1])
                    seqs[-1] = self._next_seq()
                    pend[-1] = self._open_pending(seqs[-1], frozenset({"ACK"}))
                self._send_lines(lines, seqs, [len(lines) - 1], pend, rounds=True)
                commit = pend[-1].result
            if isinstance(commit, proto.Nak):
                if commit.reason in ("order", "missing"):
                    return None
                self._request("ABORT", (), frozenset({"ACK"}))
                w = commit.what
                return {n: WriteResult(n, False, self._text(n), commit.reason, commit.lo,
                                       commit.hi, commit.unit) if n == w else
                        WriteResult(n, False, self._text(n), "aborted") for n in names}
            assert isinstance(commit, proto.Ack)
            out = {}
            for n, p in zip(names, pend[1:-1], strict=True):
                a = p.result
                text = a.value if isinstance(a, proto.Ack) else _echo(texts[n])
                old = self.values.get(n)
                self.values[n] = _with_text(old, text) if old else ParamValue(n, text, "", "", "")
                out[n] = WriteResult(n, True, text)
            self._rehash()
            if len(commit.args) > 1 and commit.args[1] != self.values_hash:
                self.reload()  # what the robot holds is the truth
                out = {n: WriteResult(n, True, self._text(n)) for n in names}
            return out
        finally:
            self._close_pending(*seqs)

    def _send_lines(self, lines: list[tuple[str, tuple]], seqs: list[int], which, pend,
                    rounds: bool = False) -> None:
        """Write the lines ``which`` in one burst, then (``rounds``) again and again the
        unanswered ones, until all are answered or the rounds run out."""
        framed = [proto.encode(v, s, *a) for (v, a), s in zip(lines, seqs, strict=True)]
        todo = list(which)
        # Many lines at once: a line lost ``retries`` times in a row is no longer rare,
        # so the unanswered ones go again for three times as many rounds.
        n_rounds = 3 * (self.retries + 1) if rounds else 1
        for attempt in range(n_rounds):
            todo = [i for i in todo if not pend[i].done.is_set()]
            if not todo:
                return
            if attempt:
                self.stats.retries += len(todo)
            self._write(b"".join(framed[i] for i in todo))
            self.stats.sent += len(todo)
            end = time.monotonic() + self.timeout_s * (1 + len(todo) / 20)
            while time.monotonic() < end and not all(pend[i].done.is_set() for i in todo):
                time.sleep(0.002)
        if rounds and any(not pend[i].done.is_set() for i in todo):
            self.stats.timeouts += 1
            first = next(i for i in todo if not pend[i].done.is_set())
            raise RobotTimeout(f"{lines[first][0]}: no answer after {n_rounds} tries")

    def _text(self, name: str) -> str:
        pv = self.values.get(name)
        return pv.text if pv else ""

    def reload(self) -> dict[str, ParamValue]:
        """Read every value back: LIST, then GET by index for any item the line lost."""
        with self._lock:
            n = self.ready.n_params if self.ready is not None else None
            got: dict[int, ParamValue] = {}
            robot_hash = ""
            for _ in range(self.retries + 1):
                try:
                    lines = self._request("LIST", (), frozenset({"END"}), multi=True)
                except RobotTimeout:
                    continue
                assert isinstance(lines, list)
                for m in lines:
                    if isinstance(m, proto.ParamLine):
                        got[m.index] = _param_value(m)
                    elif isinstance(m, proto.End):
                        n, robot_hash = m.count, m.hash
                if got or n is not None:
                    break
            if n is None:
                raise RobotError("LIST: no answer")
            missing = [i for i in range(n) if i not in got]
            if missing:  # exactly the items the line lost, by index, in one burst
                self.stats.rerequested += len(missing)
                lines = [("GET", (str(i),)) for i in missing]
                seqs = [self._next_seq() for _ in lines]
                pend = [self._open_pending(s, frozenset({"VAL"})) for s in seqs]
                try:
                    self._send_lines(lines, seqs, range(len(lines)), pend, rounds=True)
                finally:
                    self._close_pending(*seqs)
                for i, p in zip(missing, pend, strict=True):
                    if not isinstance(p.result, proto.ParamLine) or p.result.index != i:
                        raise RobotError(f"GET {i}: {_why(p.result)}")
                    got[i] = _param_value(p.result)
            self.values = {got[i].name: got[i] for i in range(n)}
            self._rehash()
            if robot_hash and robot_hash != self.values_hash:
                self.stats.changes_seen += 1  # changed while being read: once more
                return self.reload()
            return self.values

    def _rehash(self) -> None:
        try:
            ordered = sorted(self.values.values(), key=lambda p: p.index)
            self.values_hash = proto.values_hash([p.as_float() for p in ordered])
        except (ValueError, TypeError):
            self.values_hash = ""

    def _simple(self, verb: str, *args: object) -> proto.Ack:
        reply = self._request(verb, args, frozenset({"ACK"}))
        if isinstance(reply, proto.Nak):
            raise RobotError(f"{verb}: refused ({reply.reason}{' ' + reply.lo if reply.lo else ''})")
        assert isinstance(reply, proto.Ack)
        return reply

    def save(self) -> None:
        self._simple("SAVE")

    def reset_values(self) -> None:
        """RESET: every value back to its default (in RAM; SAVE keeps them)."""
        self._simple("RESET")
        self.reload()

    def reload_saved(self) -> None:
        """RELOAD: the values SAVE stored, from EEPROM."""
        self._simple("RELOAD")
        self.reload()

    def stop(self) -> None:
        self._simple("STOP")

    def mode(self, mode: str) -> str:
        return self._simple("MODE", mode).value

    def telemetry_rate(self, rate_hz: float) -> float:
        """Ask for telemetry at ``rate_hz`` (0 stops it); returns the rate the robot runs."""
        return float(self._simple("TEL", rate_hz).value)

    def heartbeat(self) -> dict[str, str]:
        """HB: the robot's boot id, uptime, mode, values hash, unsaved flag and loop figures.
        A changed boot id, or a hash that is not this host's, re-reads the values."""
        ack = self._simple("HB")
        kv = dict(a.split("=", 1) for a in ack.args if "=" in a)
        self.health = {k: int(kv[k]) for k in ("hz", "over", "late", "dirty", "up")
                       if kv.get(k, "").isdigit()}
        boot = int(kv.get("boot", "0"))
        if self.boot_id is not None and boot != self.boot_id:
            self._on_reset(boot)
        elif kv.get("hash") and self.values_hash and kv["hash"] != self.values_hash:
            self._on_changed()
        return kv

    def calibrate(self, *args: str, on_progress: Callable[[int, int], None] | None = None,
                  timeout_s: float = CALIBRATION_TIMEOUT_S) -> tuple[str, ...]:
        """CAL: the answer's arguments. A calibration that samples for a while answers
        ``RUN`` (progress, passed to ``on_progress``) until its result; a lost line is
        asked for again with the same number, which the robot answers without starting
        over."""
        with self._lock:
            seq = self._next_seq()
            line = proto.encode("CAL", seq, *args)
            p = self._open_pending(seq, frozenset({"ACK"}))
            try:
                deadline = time.monotonic() + timeout_s
                shown = None
                while time.monotonic() < deadline:
                    self._write(line)
                    self.stats.sent += 1
                    while not p.done.wait(self.timeout_s):
                        if p.progress is not None and p.progress != shown:
                            shown = p.progress
                            if on_progress:
                                on_progress(shown.done, shown.total)
                        if time.monotonic() - max(p.heard, 0.0) > self.timeout_s:
                            break  # nothing heard for a while: ask again
                    else:
                        reply = p.result
                        if isinstance(reply, proto.Nak):
                            raise RobotError(f"CAL: refused ({reply.reason})")
                        assert isinstance(reply, proto.Ack)
                        return reply.args
                    self.stats.retries += 1
                self.stats.timeouts += 1
                raise RobotTimeout(f"CAL {' '.join(args)}: no result within {timeout_s:g} s")
            finally:
                self._close_pending(seq)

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

    def _on_changed(self) -> None:
        self.stats.changes_seen += 1
        threading.Thread(target=self._reload_quietly, daemon=True).start()

    def _reload_quietly(self) -> None:
        if not self._reloading.acquire(blocking=False):
            return
        try:
            self.reload()
        except RobotError:
            pass
        finally:
            self._reloading.release()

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
            if msg.what == "CHANGED" and msg.args and self.values_hash \
                    and msg.args[0] != self.values_hash:
                self._on_changed()
            if self.on_event:
                self.on_event(msg)
            return
        if isinstance(msg, proto.Ready) and msg.seq == 0:
            self.ready = msg
            self._ready_event.set()
            if self.boot_id is not None and msg.boot_id != self.boot_id:
                self._on_reset(msg.boot_id)
            return
        with self._pending_lock:
            seq = getattr(msg, "seq", None)
            p = self._pending.get(seq) if seq is not None else None
            if p is None or p.done.is_set():
                self.stats.stale += 1
                return
            if isinstance(msg, proto.Progress):
                p.progress, p.heard = msg, time.monotonic()
                return
            if p.multi and isinstance(msg, proto.ParamLine) and msg.listed:
                p.lines.append(msg)
                p.heard = time.monotonic()
                return
            if _verb_of(msg) not in p.verbs:
                self.stats.stale += 1
                return
            if p.multi:
                p.lines.append(msg)
            p.result = msg
            p.done.set()


def _param_value(m: proto.ParamLine) -> ParamValue:
    return ParamValue(m.name, m.value, m.lo, m.hi, m.unit, m.index, m.kind)


def _with_text(old: ParamValue, text: str) -> ParamValue:
    return ParamValue(old.name, text, old.lo, old.hi, old.unit, old.index, old.kind)


def _why(m: proto.Message | None) -> str:
    if isinstance(m, proto.Nak):
        return f"refused ({m.reason})"
    return "no answer" if m is None else "an unexpected answer"


def _echo(text: str) -> str:
    """The value a robot echoes for ``text`` (a number as its 32-bit float writes it)."""
    num = proto.parse_num(text)
    if num is None:
        return text
    return proto.fmt_num(int(num)) if "." not in text and "e" not in text.lower() and \
        num == int(num) else proto.fmt_num(proto.quantize(num))


def _verb_of(msg: proto.Message) -> str:
    return {
        proto.Ready: "READY", proto.Ack: "ACK", proto.Nak: "NAK", proto.End: "END",
        proto.Stat: "STAT",
    }.get(type(msg), "VAL" if isinstance(msg, proto.ParamLine) and not msg.listed else "PAR")
