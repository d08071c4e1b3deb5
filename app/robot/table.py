"""The robot's parameter table: which schema leaves the firmware holds, with their limits.

One table feeds the firmware's ``limits.h`` (through ``app.robot.gen_limits``), the fakebot and
the host client, so a limit is written once: in the pydantic schema.

Most entries are leaves of ``app.core.params.LabParams`` under their dotted names. Two are the
firmware's own and live in ``control.params.FirmwareParams``, under ``firmware.``:

| name                 | meaning                                                        |
|----------------------|----------------------------------------------------------------|
| firmware.stop_mode   | what "stop" puts on the L298: coast (EN low) or brake (IN1=IN2) |
| firmware.watchdog_ms | passthrough: stop the wheel if no command arrives for this long  |

The firmware runs a subset of the lab's estimators and controllers (no DCM, no LQR: the
LQR gains are designed with scipy on the host). Those choices are listed per field.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, replace
from typing import cast

from app.core.params import FieldInfo, fields

FIRMWARE_RATE_HZ = 200
"""The firmware's fixed loop rate (controller.rate_hz is a simulation setting)."""

# Which leaves the firmware holds, in which index order, and which choices it runs: the
# ``firmware`` and ``firmware_choices`` entries of each schema field (see FieldInfo).


@dataclass(frozen=True)
class RobotField:
    """One parameter the robot holds, with the choices the firmware supports."""

    info: FieldInfo
    choices: tuple[str, ...]  # supported choices (kind == "choice"), else ()

    @property
    def name(self) -> str:
        return self.info.name

    @property
    def kind(self) -> str:
        return self.info.kind

    @property
    def lo(self) -> float:
        return float(self.info.lo) if self.info.lo is not None else 0.0

    @property
    def hi(self) -> float:
        if self.info.kind == "choice":
            return float(len(self.choices) - 1)
        return float(self.info.hi) if self.info.hi is not None else 0.0

    @property
    def unit(self) -> str:
        """The unit as the wire carries it: '-' for a dimensionless number."""
        return self.info.unit or "-"

    @property
    def default(self):
        return self.info.default


def robot_fields() -> list[RobotField]:
    """The robot's parameters, in table order (the firmware's index order)."""
    held = sorted((f for f in fields() if f.firmware is not None),
                  key=lambda f: cast(int, f.firmware))  # None left out just before
    if [f.firmware for f in held] != list(range(len(held))):
        raise TypeError("the schema's firmware indices must run 0, 1, 2, ... without gaps")
    out = []
    for info in held:
        choices = info.firmware_choices or info.choices
        if info.kind == "choice":
            info = replace(info, lo=0.0, hi=float(len(choices) - 1))
        out.append(RobotField(info, tuple(choices)))
    return out


def schema_id(table: list[RobotField] | None = None) -> str:
    """Eight hex digits naming this table (names, kinds, bounds, choices), for READY."""
    table = robot_fields() if table is None else table
    text = "\n".join(
        f"{f.name}|{f.kind}|{f.lo!r}|{f.hi!r}|{f.unit}|{','.join(f.choices)}" for f in table)
    return hashlib.sha256(text.encode()).hexdigest()[:8]
