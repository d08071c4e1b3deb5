"""FakeBot: the simulated robot on a transport, with fault injection, paced in real time by
a thread of its own (one control period a tick, waking early for the host's bytes).

No line can stop the loop: a frame the robot model fails on is counted as bad and printed
once to stderr, and the loop goes on.
"""

from __future__ import annotations

import select
import sys
import threading
import time
from pathlib import Path

from app.core.params import LabParams
from app.robot import protocol as proto
from app.robot.fakebot.faults import Faults, FaultyLine
from app.robot.fakebot.firmware import Robot
from app.robot.fakebot.transports import Pty, Tcp
from app.robot.table import FIRMWARE_RATE_HZ
from app.runtime.pacer import Pacer


class FakeBot:
    """The robot on a transport, paced in real time by a thread of its own."""

    def __init__(
        self, body: LabParams | None = None, *, transport: str = "pty", host: str = "127.0.0.1",
        port: int = 0, seed: int = 0, lean_deg: float = 0.0, faults: Faults | None = None,
        eeprom_path: Path | None = None, boot_s: float = 0.3,
    ) -> None:
        self.robot = Robot(body or LabParams(), seed, lean_deg, eeprom_path, boot_s)
        self.faults = faults or Faults()
        self.line = FaultyLine(self.faults)
        self.link = Pty() if transport == "pty" else Tcp(host, port)
        self.url = self.link.url
        self.parser = proto.LineParser(ascii_only=True)
        self._stop = threading.Event()
        self._reset_request: bool | None = None
        self._thread: threading.Thread | None = None
        self.overruns = 0
        self.cycles = 0
        self.errors = 0  # frames or ticks the model failed on (a bug, never a hang)

    # control from the outside (tests, signals)
    def reset(self, silent: bool = False) -> None:
        """Reset the robot at the next loop (silent: no READY)."""
        self._reset_request = silent

    def start(self) -> FakeBot:
        self._thread = threading.Thread(target=self._run, name="fakebot", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread:
            self._thread.join(timeout=2)
        self.link.close()

    @property
    def alive(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def __enter__(self) -> FakeBot:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    # the wire, with faults
    def _send(self, frames: list[bytes], reply: bool) -> None:
        for line in self.line.outgoing(frames, reply):
            if not self.link.write(line):
                self.robot.counters.txdrop += 1

    def _flush_delayed(self) -> None:
        for line in self.line.due():
            if not self.link.write(line):
                self.robot.counters.txdrop += 1

    def _failed(self, what: str, exc: BaseException) -> None:
        self.errors += 1
        if self.errors == 1:
            print(f"fakebot: {what} failed ({type(exc).__name__}: {exc}); the loop goes on",
                  file=sys.stderr)

    def _receive(self, data: bytes) -> None:
        robot = self.robot
        if robot.booting:
            return  # the bootloader eats what arrives while it runs
        data = self.line.incoming(data)
        st = self.parser.stats
        crc0, long0, bad0 = st.crc, st.long, st.bad
        frames = self.parser.feed(data)
        robot.counters.crc += st.crc - crc0
        robot.counters.long += st.long - long0
        robot.counters.bad += st.bad - bad0
        for frame in frames:
            try:
                answer = robot.receive(frame)
            except Exception as exc:
                robot.counters.bad += 1
                self._failed(f"the line {frame.body()!r}", exc)
                continue
            self._send(answer, reply=True)

    def _tick(self) -> None:
        robot = self.robot
        if robot.send_ready:
            robot.send_ready = False
            self._send(robot.boot_frames(), reply=False)
        try:
            frames = robot.tick()
        except Exception as exc:
            self._failed("a loop", exc)
            return
        self._send(frames, reply=False)
        self.cycles += 1

    def _run(self) -> None:
        pacer = Pacer(1.0 / FIRMWARE_RATE_HZ, time.monotonic, self._sleep_reading)
        robot = self.robot
        while not self._stop.is_set():
            if self.link.poll_connect():
                self._reset_request = False
            if self._reset_request is not None:
                silent = self._reset_request
                self._reset_request = None
                robot.reset(silent)
                self.parser = proto.LineParser(ascii_only=True)
            data = self.link.read()
            if data:
                self._receive(data)
            if not robot.booting:
                self._tick()
            self._flush_delayed()
            before = pacer.overruns
            pacer.wait()
            self.overruns += pacer.overruns - before

    def _sleep_reading(self, timeout: float) -> None:
        """Sleep ``timeout`` s (the pacer's wait), waking early for bytes from the host."""
        end = time.monotonic() + timeout
        while timeout > 0 and not self._stop.is_set():
            try:
                ready, _, _ = select.select([self.link.fileno()], [], [], timeout)
            except (OSError, ValueError):
                ready = []
                time.sleep(timeout)
            if ready:
                if self.link.poll_connect():
                    self._reset_request = False
                    break
                data = self.link.read()
                if data and self._reset_request is None:
                    self._receive(data)
                elif not data:
                    time.sleep(min(timeout, 0.001))
            self._flush_delayed()
            timeout = end - time.monotonic()
