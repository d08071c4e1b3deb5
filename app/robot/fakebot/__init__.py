"""fakebot: the simulated robot behind the exact serial protocol (docs/protocol.md).

A class without hardware rehearses the whole workflow on it, and the tests use it. It is
the firmware's behaviour wrapped around a simulated body and the same brain. Four parts:

- ``firmware``: the robot model (``Robot``): frames in, frames out, one loop a tick; its
  EEPROM image in ``eeprom``;
- ``transports``: a pseudo-terminal (its slave path is printed) or a TCP port, usable as
  ``socket://127.0.0.1:PORT`` by pyserial's ``serial_for_url``; a new TCP connection resets
  the robot, as opening the port resets many Arduinos;
- ``faults``: dropped lines, corrupted bytes, duplicated or delayed replies; ``bot`` runs
  the robot on a transport through them in real time (``FakeBot``), and resets it on
  request, silently (no READY) if asked;
- ``cli``: ``bikelab fakebot`` and ``python -m app.robot.fakebot``.
"""

from app.robot.fakebot.bot import FakeBot
from app.robot.fakebot.cli import add_fakebot_parser, configure_parser, main, run_from_args
from app.robot.fakebot.faults import Faults
from app.robot.fakebot.firmware import FIRMWARE_VERSION, Robot

__all__ = ["FIRMWARE_VERSION", "FakeBot", "Faults", "Robot", "add_fakebot_parser",
           "configure_parser", "main", "run_from_args"]
