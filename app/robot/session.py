"""The serial robot runner's names under their earlier import path (see app.robot.runner)."""

from app.robot.runner import (  # noqa: F401
    ROBOT_ID,
    AlreadyConnected,
    LinkFailed,
    NotConnected,
    RobotWriteError,
    SerialRunner,
    check_url,
    list_ports,
    parse_gains,
)

RobotSession = SerialRunner
