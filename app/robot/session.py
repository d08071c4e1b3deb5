"""The serial robot's names under their earlier import path (app.robot.runner, .link, .gains)."""

from app.robot.gains import parse_gains  # noqa: F401
from app.robot.link import (  # noqa: F401
    AlreadyConnected,
    LinkFailed,
    NotConnected,
    RobotWriteError,
    check_url,
    list_ports,
)
from app.robot.runner import ROBOT_ID, SerialRunner  # noqa: F401

RobotSession = SerialRunner
