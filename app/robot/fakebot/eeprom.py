"""The robot's EEPROM: 1 KiB, byte for byte the firmware's layout (firmware/core/robot.cpp).

| address | bytes | what |
|---|---|---|
| 0 | 2 | boot counter (little-endian), bumped at every reset |
| 4 | 2 | magic 0xB1CE |
| 6 | 8 | schema id (ASCII, the READY banner's ``schema=``) |
| 14 | 4 × n | the values, 32-bit floats in index order (a choice as its index) |
| 14 + 4n | 12 | accelerometer sensitivity x, y, z (counts per g) |
| 26 + 4n | 12 | accelerometer bias x, y, z (counts) |
| 38 + 4n | 2 | CRC-16/CCITT-FALSE of the bytes from the magic to here |

An image is used only if the magic, the schema id and the CRC check out and every value is
within its bounds; otherwise the robot starts on defaults and says why (``blank``, ``magic``,
``schema``, ``crc`` or ``range``).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from pathlib import Path

from app.robot.protocol import crc16

SIZE = 1024
MAGIC = 0xB1CE
BOOT_ADDR = 0
STORE_ADDR = 4


@dataclass(frozen=True)
class Image:
    """What SAVE stores: the values (as floats, in index order) and the accelerometer
    calibration."""

    values: tuple[float, ...]
    accel_sensitivity: tuple[float, float, float]
    accel_bias: tuple[float, float, float]


class Eeprom:
    """1 KiB of EEPROM, blank (0xFF) at first; backed by a file if given one."""

    def __init__(self, path: Path | None = None) -> None:
        self.path = path
        data = b""
        if path is not None and path.exists():
            data = path.read_bytes()[:SIZE]
        self.data = bytearray(data + b"\xff" * (SIZE - len(data)))

    def read(self, addr: int, n: int) -> bytes:
        return bytes(self.data[addr:addr + n])

    def write(self, addr: int, data: bytes) -> None:
        self.data[addr:addr + len(data)] = data
        if self.path is not None:
            self.path.write_bytes(bytes(self.data))

    def bump_boot(self) -> int:
        """The reset's boot count: the stored one plus one, never 0."""
        (n,) = struct.unpack_from("<H", self.data, BOOT_ADDR)
        n = (n + 1) & 0xFFFF or 1
        self.write(BOOT_ADDR, struct.pack("<H", n))
        return n

    def store(self, schema: str, image: Image) -> None:
        n = len(image.values)
        body = struct.pack(f"<H8s{n}f3f3f", MAGIC, schema.encode(), *image.values,
                           *image.accel_sensitivity, *image.accel_bias)
        self.write(STORE_ADDR, body + struct.pack("<H", crc16(body)))

    def load(self, schema: str, bounds: list[tuple[float, float]]) -> Image | str:
        """The stored image, or why it cannot be used."""
        n = len(bounds)
        size = struct.calcsize(f"<H8s{n}f3f3f")
        raw = self.read(STORE_ADDR, size + 2)
        (magic,) = struct.unpack_from("<H", raw)
        if magic != MAGIC:
            return "blank" if magic == 0xFFFF else "magic"  # erased EEPROM reads 0xFF
        if raw[2:10] != schema.encode():
            return "schema"
        if crc16(raw[:size]) != struct.unpack_from("<H", raw, size)[0]:
            return "crc"
        floats = struct.unpack_from(f"<{n}f3f3f", raw, 10)
        values = floats[:n]
        if not all(lo <= v <= hi for v, (lo, hi) in zip(values, bounds, strict=True)):
            return "range"
        return Image(tuple(values), tuple(floats[n:n + 3]), tuple(floats[n + 3:]))
