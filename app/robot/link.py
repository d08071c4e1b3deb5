"""The serial link's address checks, the ports this machine has, and the link's errors."""

from __future__ import annotations

import re

_URL_SOCKET = re.compile(r"^socket://([A-Za-z0-9.\-]+|\[[0-9A-Fa-f:]+\]):(\d{1,5})$")
_URL_DEVICE = re.compile(r"^(/[A-Za-z0-9._\-/]+|COM\d{1,3})$")


class RobotWriteError(ValueError):
    """The robot refused a write (NAK) or never answered it; nothing changed."""

    def __init__(self, name: str, reason: str, message: str, lo: str = "", hi: str = "",
                 unit: str = "", value: str = "") -> None:
        super().__init__(message)
        self.name, self.reason = name, reason
        self.lo, self.hi, self.unit, self.value = lo, hi, unit, value

    def as_dict(self) -> dict[str, str]:
        return {"field": self.name, "msg": str(self), "reason": self.reason, "lo": self.lo,
                "hi": self.hi, "unit": self.unit, "value": self.value}


class NotConnected(RuntimeError):
    """No robot is connected."""


class AlreadyConnected(RuntimeError):
    """A robot is connected (or being reconnected): disconnect it first."""


class LinkFailed(RuntimeError):
    """The port could not be opened, or no robot answered on it."""


def check_url(url: str) -> str:
    """A device path (``/dev/ttyACM0``, ``COM3``) or ``socket://host:port``; else ValueError."""
    url = url.strip() if isinstance(url, str) else ""
    m = _URL_SOCKET.match(url)
    if m:
        if not 1 <= int(m.group(2)) <= 65535:
            raise ValueError(f"{url!r}: the TCP port must be 1 to 65535")
        return url
    if _URL_DEVICE.match(url) and ".." not in url:
        return url
    raise ValueError(f"{url!r} is not a serial device path (e.g. /dev/ttyACM0) or a "
                     "socket://host:port URL")


def list_ports() -> list[dict[str, str]]:
    """The serial ports this machine has (pyserial's list)."""
    from serial.tools import list_ports as lp

    return [{"device": p.device, "description": p.description or "", "hwid": p.hwid or ""}
            for p in sorted(lp.comports(), key=lambda p: p.device)]
