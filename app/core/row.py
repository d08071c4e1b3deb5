"""Row: the record of one control period, the only shape it has.

Its fields, in order, are the CSV columns (``bikelab simulate --csv`` and ``GET
/api/telemetry.csv`` alike), the telemetry ring's columns, the plot series, the layout of
the rows the bikes' worker process sends, and the numbers a display state is built from.

A quantity a runner does not know is NaN, never a guess: a real robot has no true lean
(only its estimate), no current sensor and no push to report. Flags (``armed``,
``fallen``, ``current_limited``, ``watchdog``) are 0 or 1 (``current_limited`` is NaN where
the brain does not report its current bound's clamp: the firmware's telemetry has none);
pins and duty are whole numbers.
"""

from __future__ import annotations

import io
import math
import operator
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, fields
from typing import Any, TextIO

NAN = math.nan


@dataclass(frozen=True, slots=True)
class Row:
    """One control period: the truth (where known), the brain's belief, the bridge."""

    t_s: float
    lean_deg: float  # the true lean, positive to the left (NaN on a real robot)
    lean_est_deg: float  # the brain's estimate
    gravity_lean_deg: float  # the lean the accelerometer alone gives
    lean_rate_deg_s: float
    wheel_speed_rad_s: float  # relative to the frame
    wheel_speed_est_rad_s: float  # as the brain has it from the encoder
    wheel_angle_rad: float
    pwm_duty: int  # 0..255
    in1: int
    in2: int
    motor_current_a: float
    motor_torque_nm: float
    torque_demand_nm: float  # what the controller asked for
    current_limited: int  # 1 while the brain's current bound cuts the torque (NaN: not reported)
    push_force_n: float  # mean force of pushes over the period (N, positive to the left)
    armed: int  # 1 while the safety lets the motor run
    fallen: int  # 1 once the frame touched the ground
    watchdog: int  # 1 while the robot's watchdog holds the wheel stopped

    def values(self) -> tuple[float, ...]:
        """The fields in column order."""
        return _getter(self)

    @classmethod
    def unknown(cls, **known: float) -> Row:
        """A row of what a runner knows (``known``, by field name): every other number is
        NaN (not known), every other flag, pin and duty 0 (not raised, not driven)."""
        wrong = sorted(set(known) - set(FIELDS))
        if wrong:
            raise TypeError(f"not a Row field: {', '.join(wrong)}")
        values: list[Any] = [known.get(name, 0 if integral else NAN)
                             for name, integral in zip(FIELDS, INTEGRAL, strict=True)]
        return cls(*values)

    @classmethod
    def of(cls, values: Sequence[float]) -> Row:
        """A row from values in column order (e.g. one line of the telemetry ring)."""
        if len(values) != WIDTH:
            raise ValueError(f"a row has {WIDTH} values, not {len(values)}")
        columns: list[Any] = [_as_int(v) if integral else float(v)
                              for v, integral in zip(values, INTEGRAL, strict=True)]
        return cls(*columns)


FIELDS: tuple[str, ...] = tuple(f.name for f in fields(Row))
WIDTH = len(FIELDS)
INDEX: dict[str, int] = {name: i for i, name in enumerate(FIELDS)}
INTEGRAL: tuple[bool, ...] = tuple(f.type == "int" for f in fields(Row))
_getter = operator.attrgetter(*FIELDS)


def _as_int(value: float) -> float | int:
    return int(value) if math.isfinite(value) else NAN


def _cell(value: float, integral: bool) -> str:
    if value != value:  # NaN: unknown
        return "nan"
    if integral:
        return str(int(value))
    return repr(float(value))  # full precision: the shortest text that reads back exact


def csv_header() -> str:
    return ",".join(FIELDS) + "\n"


def csv_line(values: Sequence[float]) -> str:
    """One row as a CSV line, every number at full precision."""
    return ",".join(_cell(v, i) for v, i in zip(values, INTEGRAL, strict=True)) + "\n"


def to_csv(rows: Iterable[Sequence[float]]) -> str:
    """A header and the rows (values in column order), as the CSV every writer uses."""
    out = io.StringIO()
    out.write(csv_header())
    for r in rows:
        out.write(csv_line(r))
    return out.getvalue()


def csv_recorder(out: TextIO) -> Callable[[Row], None]:
    """Write the header to ``out`` and give back an ``on_record`` writing each row it is
    handed as one line: a headless run's ``--csv``. The caller opens and closes ``out``."""
    out.write(csv_header())

    def on_record(row: Row) -> None:
        out.write(csv_line(row.values()))

    return on_record
