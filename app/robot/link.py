"""The serial link's address checks, the ports this machine has, and the link's errors."""

from __future__ import annotations

import ipaddress
import re

_PORT = r"(?:6553[0-5]|655[0-2][0-9]|65[0-4][0-9]{2}|6[0-4][0-9]{3}|[1-5][0-9]{4}|[1-9][0-9]{0,3})"
_HOST = r"(?:[A-Za-z0-9.\-]+|\[[0-9A-Fa-f:]+\])"
# A device path: no "..", so no climbing out of /dev (a dot is always followed by another
# character, or ends the path).
_DEVICE = r"(?:/(?:[A-Za-z0-9_/\-]|\.[A-Za-z0-9_/\-])+\.?|/\.|COM[0-9]{1,3})"
URL_PATTERN = f"^(?:socket://{_HOST}:{_PORT}|{_DEVICE})$"
"""What ``check_url`` accepts, as the HTTP API's schema states it (ECMA and Python alike)."""
_URL = re.compile(URL_PATTERN.removeprefix("^").removesuffix("$"))
_URL_SOCKET = re.compile(rf"socket://({_HOST}):([0-9]+)")
LOOPBACK_NAMES = frozenset({"localhost"})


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
    """A device path (``/dev/ttyACM0``, ``COM3``) or ``socket://host:port`` (surrounding
    spaces dropped); else ValueError."""
    return check_url_exact(url.strip() if isinstance(url, str) else "")


def check_url_exact(url: str) -> str:
    """``url`` if it matches ``URL_PATTERN`` exactly; else ValueError saying what is wrong."""
    if isinstance(url, str) and _URL.fullmatch(url):
        return url
    m = _URL_SOCKET.fullmatch(url) if isinstance(url, str) else None
    if m:
        raise ValueError(f"{url!r}: the TCP port must be 1 to 65535")
    raise ValueError(f"{url!r} is not a serial device path (e.g. /dev/ttyACM0) or a "
                     "socket://host:port URL")


class HostRefused(ValueError):
    """A socket:// robot on a host that is neither this machine nor allowed."""


def check_host(url: str, allowed: frozenset[str] = frozenset()) -> str:
    """``url`` if it is a device path, or a ``socket://`` URL whose host is loopback
    (127.0.0.0/8, ::1, localhost) or one of ``allowed`` (``BIKELAB_ROBOT_HOSTS``); else
    HostRefused. Nothing is looked up or opened."""
    m = _URL_SOCKET.fullmatch(url)
    if not m:
        return url
    host = m.group(1).strip("[]").lower()
    if host in LOOPBACK_NAMES or host in {h.lower() for h in allowed}:
        return url
    try:
        if ipaddress.ip_address(host).is_loopback:
            return url
    except ValueError:
        pass
    raise HostRefused(f"socket://{m.group(1)}: a robot on the network must be on this machine "
                      "(127.0.0.1, localhost) or its host listed in BIKELAB_ROBOT_HOSTS")


def list_ports() -> list[dict[str, str]]:
    """The serial ports this machine has (pyserial's list)."""
    from serial.tools import list_ports as lp

    return [{"device": p.device, "description": p.description or "", "hwid": p.hwid or ""}
            for p in sorted(lp.comports(), key=lambda p: p.device)]
