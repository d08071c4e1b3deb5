"""The firmware's binary as a brain: control/hw.py's ``Brain`` in lock-step on the emulated
ATmega32U4 (firmware/pil/pil.py composes it with a SimPlant), and the cycle budget it
keeps per control period.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass, field
from pathlib import Path

from app.robot import protocol as proto
from control.hw import BridgeCommand, RawSample

if __package__:
    from . import board as _board
else:  # pragma: no cover - loaded by path, beside pil.py
    _board = sys.modules.get("bikelab_pil_board")
    if _board is None:
        import importlib.util

        _spec = importlib.util.spec_from_file_location(
            "bikelab_pil_board", Path(__file__).with_name("board.py"))
        _board = importlib.util.module_from_spec(_spec)
        sys.modules["bikelab_pil_board"] = _board
        _spec.loader.exec_module(_board)

Board, F_CPU = _board.Board, _board.F_CPU
RATE_HZ = 200
PERIOD_CYCLES = F_CPU // RATE_HZ  # 80,000: one 5 ms control period


@dataclass
class Budget:
    """Cycles the firmware spent per control period, from the emulator's cycle counter."""

    control: list[int] = field(default_factory=list)  # sensor read .. next poll of the link
    protocol: list[int] = field(default_factory=list)  # host lines handled in that period
    link: list[int] = field(default_factory=list)  # of both, in the USART's driver

    def total(self) -> list[int]:
        return [c + p for c, p in zip(self.control, self.protocol, strict=True)]

    def summary(self) -> dict:
        tot = self.total()
        if not tot:
            return {"periods": 0}
        order = sorted(range(len(tot)), key=tot.__getitem__)
        med, worst = order[len(order) // 2], order[-1]
        ctl = sorted(self.control)
        without = sorted(t - k for t, k in zip(tot, self.link, strict=True))
        return {
            "periods": len(tot),
            "period_cycles": PERIOD_CYCLES,
            "median_cycles": tot[med],
            "max_cycles": tot[worst],
            "median_pct": round(100.0 * tot[med] / PERIOD_CYCLES, 2),
            "max_pct": round(100.0 * tot[worst] / PERIOD_CYCLES, 2),
            "control_median_cycles": ctl[len(ctl) // 2],
            "control_max_cycles": ctl[-1],
            "protocol_max_cycles": max(self.protocol),
            "link_driver_max_cycles": max(self.link),
            "without_link_driver_max_cycles": without[-1],
        }



NO_TELEMETRY = proto.Telemetry(cycle=0, t_ms=0, lean_deg=0.0, lean_rate_deg_s=0.0,
                               wheel_speed_rad_s=0.0, torque_nm=0.0, in1=0, in2=0, pwm=0,
                               armed=True, mode="tune")


class AvrBrain:
    """The firmware's binary on the emulated ATmega32U4 as a brain (control/hw.py's
    ``Brain``), in lock-step: ``update(sample, dt)`` hands it the registers that changed and
    the encoder's count, runs the AVR for dt's cycles (16,000 for a 1 ms physics step) and
    reads the pins it drives. Its control period is its own (Timer0's 5 ms).

    Its belief is what its latest TEL line says (lean, wheel speed, torque, armed); the
    gravity-only lean and the current bound's clamp are not on the wire (NaN). ``events``
    is its EVT lines with the brain's time, the seconds it has run in lock-step.
    """

    lockstep = True
    gravity_lean_rad = math.nan  # not on the wire
    current_limited = math.nan  # the firmware does not report its current bound's clamp

    def __init__(self, board: Board, keep_raw: bool = False) -> None:
        self.board = board
        self.keep_raw = keep_raw  # keep the bytes as sent, for a link (take_raw)
        self.events: list[tuple[float, str]] = []  # (brain time, EVT text)
        self.replies: list[proto.Frame] = []  # every other line the firmware sent
        self.budget = Budget()
        self.ready_banners = 0
        self.t_s = 0.0
        self._raw = bytearray()
        self._cycles: tuple[float, int] = (0.0, 0)  # (dt, cycles in it)
        self.restart_link()
        self._telemetry(NO_TELEMETRY)

    def restart_link(self) -> None:
        """After a power cycle: a new parser, sequence numbers from 1, every register anew."""
        self.parser = proto.LineParser()
        self._seq = 0
        self._last: tuple = (None, None, None)

    def _telemetry(self, tel: proto.Telemetry) -> None:
        self.tel = tel
        self.lean_rad = math.radians(tel.lean_deg)
        self.wheel_speed_rad_s = tel.wheel_speed_rad_s
        self.torque_demand_nm = tel.torque_nm
        self.armed = tel.armed

    @property
    def watchdog(self) -> bool:
        """The latest event is the link watchdog's stop."""
        return bool(self.events) and self.events[-1][1].endswith("WDT")

    def update(self, sample: RawSample, dt: float) -> BridgeCommand:
        """One physics step of lock-step: the pins the AVR drives at its end."""
        self.t_s += dt
        self.tick(sample, dt)
        pins = self.board.pins()
        return BridgeCommand(pins.in1, pins.in2, pins.pwm)

    def tick(self, sample: RawSample, dt: float) -> None:
        """Run the AVR for ``dt`` with these registers (the bike held or moving)."""
        board = self.board
        a, g, m = self._last
        if sample.accel is not a:
            board.accel(*sample.accel)
        if sample.gyro is not g:
            board.gyro(*sample.gyro)
        if sample.mag is not m:
            board.mag(*sample.mag)
        self._last = (sample.accel, sample.gyro, sample.mag)
        if self._cycles[0] != dt:
            self._cycles = (dt, round(F_CPU * dt))
        board.step(self._cycles[1], sample.encoder_count)
        self._take_output()
        work = board.work()
        if work:
            self.budget.control.extend(w for w, _, _ in work)
            self.budget.protocol.extend(p for _, p, _ in work)
            self.budget.link.extend(k for _, _, k in work)

    def send(self, verb: str, *args: object) -> int:
        """Queue a line for the firmware; its sequence number."""
        self._seq = (self._seq % 0xFFFF) + 1
        self.board.write(proto.encode(verb, self._seq, *args))
        return self._seq

    def _take_output(self) -> None:
        data = self.board.read()
        if not data:
            return
        if self.keep_raw:
            self._raw += data
        for frame in self.parser.feed(data):
            if frame.verb == "TEL":
                msg = proto.message(frame)
                if isinstance(msg, proto.Telemetry):
                    self._telemetry(msg)
            elif frame.verb == "EVT":
                self.events.append((self.t_s, " ".join(frame.args)))
            elif frame.verb == "RAW":
                pass
            else:
                if frame.verb == "READY":
                    self.ready_banners += 1
                self.replies.append(frame)

    def take_raw(self) -> bytes:
        """The bytes the firmware sent since the last call (with keep_raw)."""
        out = bytes(self._raw)
        self._raw.clear()
        return out
