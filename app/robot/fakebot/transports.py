"""fakebot's transports: a pseudo-terminal (a client opens its slave path) or a TCP port
(``socket://HOST:PORT`` for pyserial's ``serial_for_url``), one client at a time."""

from __future__ import annotations

import contextlib
import errno
import os
import socket
import tty


def open_raw_pty() -> tuple[int, int, str]:
    """A pseudo-terminal in raw mode, its master non-blocking: (master, slave, slave path)."""
    master, slave = os.openpty()
    tty.setraw(slave)
    os.set_blocking(master, False)
    return master, slave, os.ttyname(slave)


class Pty:
    """A pseudo-terminal: we hold the master, a client opens the slave path."""

    def __init__(self) -> None:
        self.master, self.slave, self.path = open_raw_pty()
        self.url = self.path

    def fileno(self) -> int:
        return self.master

    def read(self) -> bytes:
        try:
            return os.read(self.master, 4096)
        except BlockingIOError:
            return b""
        except OSError as e:
            if e.errno == errno.EIO:
                return b""
            raise

    def write(self, data: bytes) -> bool:
        try:
            return os.write(self.master, data) == len(data)
        except OSError:
            return False

    def poll_connect(self) -> bool:
        return False

    def connected(self) -> bool:
        return True

    def close(self) -> None:
        for fd in (self.master, self.slave):
            with contextlib.suppress(OSError):
                os.close(fd)


class Tcp:
    """A TCP port taking one client at a time; a new connection resets the robot (as
    opening the port resets many Arduinos)."""

    def __init__(self, host: str, port: int) -> None:
        self.server = socket.create_server((host, port))
        self.server.setblocking(False)
        self.port = self.server.getsockname()[1]
        self.url = f"socket://{host}:{self.port}"
        self.client: socket.socket | None = None

    def fileno(self) -> int:
        return self.client.fileno() if self.client else self.server.fileno()

    def poll_connect(self) -> bool:
        try:
            conn, _ = self.server.accept()
        except BlockingIOError:
            return False
        if self.client is not None:
            self.client.close()
        conn.setblocking(False)
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.client = conn
        return True

    def connected(self) -> bool:
        return self.client is not None

    def read(self) -> bytes:
        if self.client is None:
            return b""
        try:
            data = self.client.recv(4096)
        except BlockingIOError:
            return b""
        except OSError:
            data = b""
        if data == b"":
            self.client.close()
            self.client = None
        return data

    def write(self, data: bytes) -> bool:
        if self.client is None:
            return False
        try:
            return self.client.send(data) == len(data)
        except OSError:
            return False

    def close(self) -> None:
        if self.client:
            self.client.close()
        self.server.close()
