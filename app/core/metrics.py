r"""The metrics of a run: one name, one unit and one meaning for each, on every path.

``bikelab simulate`` (app/core/simbike.py's ``Summary``, one bike; its JSON keys) and
the batch simulator (app/core/sweep/: ``bikelab sweep``'s CSV columns and ``--metric``,
the Stability tab's maps) report the same quantities under these names. Each is sampled
at the end of every control period.

| name                       | unit  | simulate | sweep | meaning                                            |
|----------------------------|-------|----------|-------|----------------------------------------------------|
| fell                       |       | yes      |       | the bike went down during the run                  |
| survived                   |       |          | yes   | 1 if not down at the end, else 0 (1 − fell)        |
| fall_time_s                | s     | yes      | yes   | end of the control period it was first down in     |
| settle_time_s              | s     | yes      | yes   | last push (or the start) until it stayed within 1° |
| max_abs_lean_deg           | deg   | yes      | yes   | largest \|lean\|                                   |
| peak_abs_wheel_speed_rad_s | rad/s | yes      | yes   | largest \|wheel speed relative to the frame\|      |
| peak_wheel_fraction        |       |          | yes   | that over the motor's no-load speed                |
| final_lean_deg             | deg   | yes      | yes   | lean at the end                                    |
| rms_lean_deg               | deg   | yes      | yes   | RMS lean over the run                              |
| max_push_ns                | N·s   |          | yes   | largest push (left, at the axle) it survives       |

``max_push_ns`` is found by bisection over the push's size at one push time (app/core/sweep/).

Undefined values (the fall time of a bike that stands, the settle time of one that fell
or never settled) are ``null`` in simulate's JSON and NaN (an empty CSV cell) in a sweep.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Metric:
    name: str
    unit: str
    meaning: str
    simulate: bool  # reported by ``bikelab simulate`` (``Summary``)
    sweep: bool  # reported by the batch simulator


METRICS: tuple[Metric, ...] = (
    Metric("fell", "", "the bike went down during the run", True, False),
    Metric("survived", "", "1 if not down at the end, else 0 (1 − fell)", False, True),
    Metric("fall_time_s", "s", "end of the control period it was first down in", True, True),
    Metric("settle_time_s", "s", "last push (or the start) until it stayed within 1°", True, True),
    Metric("max_abs_lean_deg", "deg", "largest |lean|", True, True),
    Metric("peak_abs_wheel_speed_rad_s", "rad/s", "largest |wheel speed relative to the frame|",
           True, True),
    Metric("peak_wheel_fraction", "", "largest |wheel speed| over the motor's no-load speed", False, True),
    Metric("final_lean_deg", "deg", "lean at the end", True, True),
    Metric("rms_lean_deg", "deg", "RMS lean over the run", True, True),
    Metric("max_push_ns", "N·s", "largest push (left, at the axle) it survives", False, True),
)

SIMULATE_METRICS = tuple(m.name for m in METRICS if m.simulate)
SWEEP_UNITS = {m.name: m.unit for m in METRICS if m.sweep}  # name -> unit, in table order
