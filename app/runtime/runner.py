"""The Runner interface a Session drives, and the runner that steps a SimBike in-process.

A runner is what actually moves a bike: a ``SimBike`` in this process
(``InProcessRunner``), one in the bikes' worker process (``app.runtime.worker``), or the
real robot on a serial link (``app.robot.runner``). It takes typed, frozen commands (the
``app.core.actions`` models) and says which it can take (``capabilities``; why not, for
the rest, in ``refusals``). It delivers one ``Row`` per control period to a ``RowSink``,
the Session, in order, from whichever thread moves the bike.

The order of composition is always the same: the runner is built first (by the registry
through its ``RunnerFactory``, or by the Lab for the real robot), then the Session over it,
which starts it. The runner holds what it runs with (``params``, ``paused``, ``speed``);
the Session reads them from it and keeps no copy.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Mapping
from typing import Any, Protocol, runtime_checkable

import numpy as np

from app.core import actions
from app.core.params import LabParams
from app.core.simbike import SimBike, boot_calibration, brain_config
from app.runtime.status import SIMULATED, LinkInfo
from control.brain import Brain
from control.calibration import Calibration
from sim.plant import SimPlant

BODY_SECTIONS = ("bike", "motor", "sensors", "physics")
SIM_COMMANDS: frozenset[type[actions.Action]] = frozenset(
    {actions.Push, actions.Reset, actions.Pause, actions.Resume, actions.Step, actions.Speed,
     actions.SetParams, actions.SetCalibration})


class RowSink(Protocol):
    """Where a runner delivers its rows (the Session)."""

    def put(self, values: tuple) -> None:
        """One row, values in ``Row`` column order."""

    def put_block(self, rows: np.ndarray) -> None:
        """Many rows at once, oldest first."""

    def restart(self, rate_hz: float) -> None:
        """The history starts again (a reset, or a new control rate ``rate_hz``)."""

    def adopt(self, params: LabParams | None = None,
              calibration: Calibration | None = None) -> None:
        """What the runner now holds, changed on its own side (a real robot's values)."""


@runtime_checkable
class Runner(Protocol):
    """What moves one bike. It is built first and a Session is then built over it (the
    registry and the Lab compose them in that order); a runner never builds a Session."""

    kind: str  # "in_process", "worker" or "serial"
    capabilities: frozenset[type[actions.Action]]
    refusals: Mapping[type[actions.Action], str]  # why each other command cannot be done

    @property
    def params(self) -> LabParams:
        """The parameters the bike runs with (the Session starts from these)."""

    @property
    def paused(self) -> bool:
        """Whether the bike's time stands still (a real robot's never does)."""

    @property
    def speed(self) -> float:
        """Simulated seconds per wall second (1 for a real robot)."""

    def start(self, sink: RowSink) -> Calibration:
        """Begin delivering rows to ``sink`` (the first at once, where there is one)."""

    def apply(self, command: actions.Action) -> Any:
        """Carry out one command (one of ``capabilities``); Reset answers the calibration,
        SetParams may answer the parameters really in force."""

    def tick(self, tick_s: float) -> int:
        """One real-time loop tick of ``tick_s`` wall seconds; the periods run."""

    def link(self) -> LinkInfo:
        """The link's state, for the status."""

    def close(self) -> None:
        """Free what the runner holds elsewhere."""


RunnerFactory = Callable[[LabParams, int], Runner]
"""How the registry builds a bike's runner from its parameters and seed
(``InProcessRunner`` itself, or ``Worker.runner``)."""


class InProcessRunner:
    """A SimBike stepped in this process, in whole control periods of wall time × speed."""

    kind = "in_process"
    capabilities = SIM_COMMANDS
    refusals: Mapping[type[actions.Action], str] = {}

    def __init__(self, params: LabParams | None = None, seed: int = 0,
                 lean_deg: float = 2.0) -> None:
        self.lock = threading.RLock()
        self.bike = SimBike.from_params(params or LabParams(), seed=seed, lean_deg=lean_deg)
        self.paused = False
        self.speed = 1.0
        self._step_requests = 0
        self._time_debt_s = 0.0
        self._sink: RowSink | None = None

    @property
    def params(self) -> LabParams:
        return self.bike.params

    def start(self, sink: RowSink) -> Calibration:
        self._sink = sink
        with self.lock:
            sink.put(self.bike.row().values())
        return self.bike.calibration

    def link(self) -> LinkInfo:
        return SIMULATED

    def close(self) -> None:
        self._sink = None

    def tick(self, tick_s: float) -> int:
        with self.lock:
            bike = self.bike
            if self.paused:
                n, self._step_requests = self._step_requests, 0
            else:
                dt = bike.dt_control
                self._time_debt_s += tick_s * self.speed
                n = int(self._time_debt_s / dt + 1e-9)
                self._time_debt_s -= n * dt
            sink = self._sink
            for _ in range(n):
                bike.step()
                if sink is not None:
                    sink.put(bike.row().values())
        return n

    def apply(self, command: actions.Action) -> Any:
        with self.lock:
            match command:
                case actions.Push(impulse_ns=j, height_m=h):
                    self.bike.plant.push(j, h)
                case actions.Reset(lean_deg=lean):
                    return self._reset(lean)
                case actions.Pause():
                    self.paused = True
                case actions.Resume():
                    self.paused = False
                case actions.Step(periods=n):
                    self.paused = True
                    self._step_requests += n
                case actions.Speed(speed=v):
                    self.speed = v
                case actions.SetParams(params=p):
                    self._install(p)
                case actions.SetCalibration(calibration=c):
                    self.bike.calibration = c
                    self.bike.brain.configure(brain_config(self.bike.params, c))
                case _:
                    raise TypeError(f"not a command this runner takes: {command!r}")
        return None

    def _reset(self, lean_deg: float) -> Calibration:
        bike = self.bike
        accel = bike.calibration
        bike.plant.reset(lean_deg)
        gyro = boot_calibration(bike.plant, bike.params)
        bike.calibration = Calibration(accel.accel_sensitivity, accel.accel_bias,
                                       gyro.gyro_bias, source=accel.source)
        bike.brain = Brain(brain_config(bike.params, bike.calibration))
        self._time_debt_s = 0.0
        bike.plant.take_pushed_ns()  # a push under way before the reset is not counted
        if self._sink is not None:
            self._sink.restart(bike.params.controller.rate_hz)
            self._sink.put(bike.row().values())
        return bike.calibration

    def _install(self, new: LabParams) -> None:
        bike = self.bike
        old = bike.params
        if new == old:
            return
        if any(getattr(old, s) != getattr(new, s) for s in BODY_SECTIONS):
            plant = SimPlant(new.bike, new.motor, new.sensors, new.physics, bike.rng)
            plant.carry_over(bike.plant)
            bike.plant = plant
        bike.params = new
        bike.brain.configure(brain_config(new, bike.calibration))
        if new.controller.rate_hz != old.controller.rate_hz and self._sink is not None:
            self._sink.restart(new.controller.rate_hz)
