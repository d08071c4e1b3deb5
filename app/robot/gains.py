"""The robot's values as text: the schema's types from the wire's, and the gains file.

``NAME = VALUE  # range unit`` lines, one per value the robot holds; ``parse_gains``
checks a file against the robot's own bounds before anything is written.
"""

from __future__ import annotations

from typing import Any

from app.robot import protocol as proto
from app.robot.table import robot_fields

ROBOT_FIELDS = {f.name: f for f in robot_fields()}


def value_for(name: str, text: str) -> Any:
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


def wire(value: Any) -> str:
    """A value as the wire writes it."""
    if isinstance(value, bool):
        return "1" if value else "0"
    if isinstance(value, int | float):
        return proto.fmt_num(value)
    return str(value)


def gains_text(client) -> str:
    """Every value ``client`` (a connected ``RobotClient``) holds, as a gains file."""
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
