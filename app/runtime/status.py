"""What a bike is doing, as an enum plus flags; words only where a person reads them.

``classify`` decides the status once, from the newest ``Row`` and what the runner knows
of its link; ``render`` (the API's and the 3D label's ``status`` text) and ``headline``
(the panel's first line) are the only places it becomes words. Nothing reads the words
back.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

from app.core.row import Row

SATURATION_FRACTION = 0.9  # of the no-load speed: past it the wheel has no torque left


class Status(enum.StrEnum):
    """One of these at a time, the first that applies in this order."""

    DISCONNECTED = "disconnected"  # a real robot with no link
    CONNECTING = "connecting"
    LINK_LOST = "link_lost"  # the robot stopped answering (its watchdog stops the wheel)
    FALLEN = "fallen"
    STOPPED = "stopped"  # a real robot told to hold the wheel
    WATCHDOG_STOP = "watchdog_stop"  # the robot's watchdog stopped the wheel: no host command
    CUT_OFF = "cut_off"  # tilted past the cut-off: the safety cut the motor
    MOTOR_OFF = "motor_off"  # no controller: falling freely
    BALANCING = "balancing"


class Flags(enum.IntFlag):
    """Warnings that may come with any status."""

    NONE = 0
    WHEEL_SATURATED = enum.auto()
    CURRENT_LIMIT = enum.auto()  # the brain's current bound cut the torque it asked for
    PAUSED = enum.auto()


class Link(enum.StrEnum):
    UP = "up"
    CONNECTING = "connecting"
    LOST = "lost"
    DOWN = "down"


@dataclass(frozen=True, slots=True)
class LinkInfo:
    """What a runner says of its link: state, a held wheel, and a note for the words."""

    link: Link = Link.UP
    stopped: bool = False
    note: str = ""


SIMULATED = LinkInfo()

WORDS = {
    Status.DISCONNECTED: "not connected",
    Status.CONNECTING: "connecting",
    Status.LINK_LOST: "link lost",
    Status.FALLEN: "fallen",
    Status.STOPPED: "motor cut: stopped",
    Status.WATCHDOG_STOP: "motor cut: the watchdog stopped the wheel",
    Status.CUT_OFF: "motor cut: tilted past the cutoff",
    Status.MOTOR_OFF: "motor off: falling freely",
    Status.BALANCING: "balancing",
}
HEADLINES = {
    Status.DISCONNECTED: "**NOT CONNECTED**",
    Status.CONNECTING: "**CONNECTING**",
    Status.LINK_LOST: "**LINK LOST**: the robot does not answer",
    Status.FALLEN: "**FALLEN**: press Reset to stand it up",
    Status.STOPPED: "**STOPPED**: the wheel is held",
    Status.WATCHDOG_STOP: "**MOTOR CUT**: the watchdog stopped the wheel",
    Status.CUT_OFF: "**MOTOR CUT**: tilted past the cut-off",
    Status.MOTOR_OFF: "**MOTOR OFF**: falling freely",
    Status.BALANCING: "**BALANCING**",
}
FLAG_WORDS = {
    Flags.WHEEL_SATURATED: "wheel saturated",
    Flags.CURRENT_LIMIT: "torque cut to the current limit",
    Flags.PAUSED: "paused",
}
_LINK_STATUS = {Link.DOWN: Status.DISCONNECTED, Link.CONNECTING: Status.CONNECTING,
                Link.LOST: Status.LINK_LOST}


def classify(row: Row, *, controller_off: bool, no_load_speed_rad_s: float, paused: bool,
             link: LinkInfo = SIMULATED) -> tuple[Status, Flags]:
    """The status and flags of a bike whose newest row is ``row``."""
    if link.link is not Link.UP:
        status = _LINK_STATUS[link.link]
    elif row.fallen:
        status = Status.FALLEN
    elif link.stopped:
        status = Status.STOPPED
    elif not row.armed:
        status = Status.WATCHDOG_STOP if row.watchdog else Status.CUT_OFF
    elif controller_off:
        status = Status.MOTOR_OFF
    else:
        status = Status.BALANCING
    flags = Flags.NONE
    wheel = row.wheel_speed_rad_s  # the truth, or what the brain has where it is unknown
    if not math.isfinite(wheel):
        wheel = row.wheel_speed_est_rad_s
    if math.isfinite(wheel) and abs(wheel) > SATURATION_FRACTION * no_load_speed_rad_s:
        flags |= Flags.WHEEL_SATURATED
    if row.current_limited == 1:  # the brain's current bound clamped (NaN: not reported)
        flags |= Flags.CURRENT_LIMIT
    if paused:
        flags |= Flags.PAUSED
    return status, flags


def flag_names(flags: Flags) -> tuple[str, ...]:
    """The flags as stable names (``wheel_saturated``, ...), for the state's ``flags``."""
    # Each of FLAG_WORDS is one flag, so it has a name (only a combination may have none).
    return tuple(f.name.lower() for f in FLAG_WORDS if f in flags)  # type: ignore[union-attr]


def _flags(names: tuple[str, ...] | Flags) -> Flags:
    if isinstance(names, Flags):
        return names
    out = Flags.NONE
    for n in names:
        out |= Flags[n.upper()]
    return out


def render(status: Status, flags: tuple[str, ...] | Flags = Flags.NONE, note: str = "") -> str:
    """The status in words: ``balancing, wheel saturated`` or
    ``link lost (real robot, ...)``."""
    words = [WORDS[status] + (f" ({note})" if note else "")]
    fl = _flags(flags)
    words += [w for f, w in FLAG_WORDS.items() if f in fl]
    return ", ".join(words)


def headline(status: Status, flags: tuple[str, ...] | Flags = Flags.NONE) -> str:
    """The panel's headline in markdown: the status in capitals, then any warnings."""
    fl = _flags(flags)
    extra = [w for f, w in FLAG_WORDS.items() if f in fl]
    return HEADLINES[Status(status)] + (f" · ⚠ {', '.join(extra)}" if extra else "")
