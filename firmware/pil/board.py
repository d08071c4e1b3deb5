"""The emulated board: pil.c (libsimavr's ATmega32U4 and the robot's wiring) over ctypes.

    build()               -> (elf, library): `firmware/build.sh --pil` and gcc, when stale
    Board(elf)            the AVR running that binary; step(cycles, encoder), pins(),
                          write()/read() on USART1, eeprom(), power_cycle(), work()

The board knows nothing of physics: firmware/pil/pil.py steps it against the simulated
body (sim/plant.py).
"""

from __future__ import annotations

import ctypes
import os
import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path

HERE = Path(__file__).resolve().parent
# The firmware tree to build (its build.sh, core/ and bikelab/): this one, or another
# checkout's (BIKELAB_PIL_FIRMWARE), built into BIKELAB_PIL_BUILD.
FIRMWARE = Path(os.environ.get("BIKELAB_PIL_FIRMWARE", HERE.parent)).resolve()
BUILD = Path(os.environ.get("BIKELAB_PIL_BUILD", FIRMWARE / "build" / "pil"))
F_CPU = 16_000_000
EEPROM_SIZE = 1024
ACCEL, GYRO, MAG = 0, 1, 2


class PilError(RuntimeError):
    """The emulator could not be built or started (one line, for the command line)."""


def _newest(paths) -> float:
    return max((p.stat().st_mtime for p in paths), default=0.0)


def _sources() -> list[Path]:
    return [*FIRMWARE.glob("core/*.cpp"), *FIRMWARE.glob("core/*.h"),
            *FIRMWARE.glob("bikelab/*.ino"), FIRMWARE / "build.sh"]


def build(out: Path | None = None) -> tuple[Path, Path]:
    """The PIL firmware (.elf) and the board library (.so), rebuilt if a source is newer."""
    out = Path(out or BUILD)
    elf, lib = out / "bikelab.elf", out / "libbikelab_pil.so"
    if not elf.exists() or elf.stat().st_mtime < _newest(_sources()):
        for tool in ("avr-gcc", "avr-g++"):
            if shutil.which(tool) is None:
                raise PilError(f"{tool} not found (apt-get install gcc-avr avr-libc arduino-core-avr)")
        # Built aside and moved in whole, so a reader never loads a half-written file.
        tmp_out = out / f"tmp-{os.getpid()}"
        env = {**os.environ, "OUT": str(tmp_out)}
        run = subprocess.run(["bash", str(FIRMWARE / "build.sh"), "--pil"], env=env,
                             capture_output=True, text=True)
        if run.returncode != 0:
            shutil.rmtree(tmp_out, ignore_errors=True)
            last = (run.stderr.strip() or run.stdout.strip()).splitlines()[-1:]
            raise PilError(f"firmware build failed: {last[0] if last else run.returncode}")
        for name in ("bikelab.hex", "bikelab.elf"):
            os.replace(tmp_out / name, out / name)
        shutil.rmtree(tmp_out, ignore_errors=True)
    src = HERE / "pil.c"
    if not lib.exists() or lib.stat().st_mtime < src.stat().st_mtime:
        if not Path("/usr/include/simavr/sim_avr.h").exists():
            raise PilError("libsimavr's headers not found (apt-get install simavr libsimavr-dev)")
        if shutil.which("gcc") is None:
            raise PilError("gcc not found (apt-get install gcc)")
        out.mkdir(parents=True, exist_ok=True)
        tmp = lib.with_suffix(f".{os.getpid()}.tmp")
        run = subprocess.run(["gcc", "-O2", "-shared", "-fPIC", "-Wall", "-Wextra", "-o", str(tmp),
                              str(src), "-lsimavr"], capture_output=True, text=True)
        if run.returncode != 0:
            raise PilError(f"board library build failed: {run.stderr.strip().splitlines()[:1]}")
        tmp.replace(lib)
    return elf, lib


def sized_symbols(elf: Path) -> dict[str, tuple[int, int]]:
    """Function (address, size) by demangled name (without LTO's clone suffixes)."""
    out = subprocess.run(["avr-nm", "-C", "-S", str(elf)], capture_output=True, text=True,
                         check=True).stdout
    table: dict[str, tuple[int, int]] = {}
    for line in out.splitlines():
        parts = line.split(" ", 3)
        if len(parts) == 4 and parts[0] and parts[2] in ("T", "t"):
            table.setdefault(parts[3].split(" [clone")[0], (int(parts[0], 16), int(parts[1], 16)))
    return table


# The USART1 driver of the PIL build (firmware/bikelab/bikelab.ino under BIKELAB_PIL): what
# the PIL binary runs where the Micro's runs the USB CDC driver (Serial_). Its cycles are
# reported apart. __vector_25 and __vector_26 are USART1's receive and transmit interrupts.
LINK_DRIVER = ("host_write(char const*, unsigned char)", "host_available()", "host_read()",
               "__vector_25", "__vector_26")


def data_symbols(elf: Path) -> dict[str, int]:
    """Data-space addresses of the linker's symbols (__bss_end and the like)."""
    out = subprocess.run(["avr-nm", str(elf)], capture_output=True, text=True, check=True).stdout
    table = {}
    for line in out.splitlines():
        parts = line.split()
        if len(parts) == 3 and parts[2].startswith("_") and int(parts[0], 16) >= 0x800000:
            table[parts[2]] = int(parts[0], 16) - 0x800000
    return table


def symbols(elf: Path) -> dict[str, int]:
    """Function addresses by demangled name (without LTO's clone suffixes)."""
    nm = shutil.which("avr-nm")
    if nm is None:
        raise PilError("avr-nm not found (apt-get install binutils-avr)")
    out = subprocess.run([nm, "-C", str(elf)], capture_output=True, text=True, check=True).stdout
    table: dict[str, int] = {}
    for line in out.splitlines():
        parts = line.split(" ", 2)
        if len(parts) == 3 and parts[0] and parts[1] in ("T", "t"):
            name = parts[2].split(" [clone")[0]
            table.setdefault(name, int(parts[0], 16))
    return table


_lib_cache: dict[Path, ctypes.CDLL] = {}


def _load(lib: Path) -> ctypes.CDLL:
    if lib in _lib_cache:
        return _lib_cache[lib]
    c = ctypes.CDLL(str(lib))
    P, I, U32, U64 = ctypes.c_void_p, ctypes.c_int, ctypes.c_uint32, ctypes.c_uint64
    IP = ctypes.POINTER(ctypes.c_int)
    sig = {
        "pil_new": (P, [ctypes.c_char_p]),
        "pil_free": (None, [P]),
        "pil_reset": (None, [P]),
        "pil_step": (I, [P, U32, ctypes.c_int32]),
        "pil_pins": (None, [P, IP, IP, IP]),
        "pil_accel": (None, [P, I, I, I]),
        "pil_gyro": (None, [P, I, I, I]),
        "pil_mag": (None, [P, I, I, I]),
        "pil_chip_reg": (ctypes.c_uint8, [P, I, I]),
        "pil_unknown_addr_count": (U32, [P]),
        "pil_twi_bytes": (U32, [P]),
        "pil_uart_write": (I, [P, ctypes.c_char_p, I]),
        "pil_uart_read": (I, [P, ctypes.c_char_p, I]),
        "pil_uart_pending": (U32, [P]),
        "pil_set_rx_gap": (None, [P, U32]),
        "pil_eeprom_get": (I, [P, ctypes.c_char_p, I]),
        "pil_eeprom_set": (I, [P, ctypes.c_char_p, I]),
        "pil_cycles": (U64, [P]),
        "pil_ram": (None, [P, U32, ctypes.c_char_p, U32, I]),
        "pil_state": (I, [P]),
        "pil_encoder": (ctypes.c_int32, [P]),
        "pil_set_encoder": (None, [P, ctypes.c_int32]),
        "pil_marks": (None, [P, U32, U32, U32, U32]),
        "pil_profile": (None, [P, I, ctypes.POINTER(U32)]),
        "pil_link_ranges": (None, [P, ctypes.POINTER(U32), ctypes.POINTER(U32), U32]),
        "pil_work_clear": (None, [P]),
        "pil_work": (U32, [P, ctypes.POINTER(U32), ctypes.POINTER(U32), ctypes.POINTER(U32), U32]),
    }
    for name, (res, args) in sig.items():
        f = getattr(c, name)
        f.restype, f.argtypes = res, args
    _lib_cache[lib] = c
    return c


def _quietly(fn, *args):
    """Call fn with the process's stdout closed (libsimavr prints what it loads)."""
    import sys

    sys.stdout.flush()
    saved = os.dup(1)
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        return fn(*args)
    finally:
        ctypes.CDLL(None).fflush(None)
        os.dup2(saved, 1)
        os.close(saved)
        os.close(devnull)


@dataclass(frozen=True)
class Pins:
    in1: int
    in2: int
    pwm: int  # ENA duty as the 8-bit value it equals (0..255)
    duty: float  # the same, 0..1, from Timer1's OCR1A over TOP


# simavr's core states (sim_avr.h): limbo, stopped, running, sleeping, step, step done,
# done, crashed.
CPU_DONE, CPU_CRASHED = 6, 7


class Board:
    """The ATmega32U4 running ``elf`` with the robot's board around it."""

    def __init__(self, elf: Path, lib: Path, eeprom: bytes | None = None) -> None:
        self._c = _load(Path(lib))
        self._p = _quietly(self._c.pil_new, str(elf).encode())
        if not self._p:
            raise PilError(f"simavr could not load {elf}")
        self.elf = Path(elf)
        data = data_symbols(self.elf)
        self._bss_end = data.get("__bss_end", data.get("_end", 0x100))
        self._paint()
        if eeprom is not None:
            self.set_eeprom(eeprom)
        self._in1 = ctypes.c_int()
        self._in2 = ctypes.c_int()
        self._duty = ctypes.c_int()
        self._buf = ctypes.create_string_buffer(65536)
        sym = symbols(self.elf)
        try:
            self.marks = (sym["read_sample(bikelab::RawSample&)"], sym["host_available()"],
                          sym["host_read()"], sym["micros"])
        except KeyError as exc:
            raise PilError(f"{elf} lacks the symbol {exc} the cycle count needs") from None
        self._c.pil_marks(self._p, *self.marks)
        sized = sized_symbols(self.elf)
        ranges = [sized[n] for n in LINK_DRIVER if n in sized]
        lo = (ctypes.c_uint32 * len(ranges))(*[a for a, _ in ranges])
        hi = (ctypes.c_uint32 * len(ranges))(*[a + n for a, n in ranges])
        self._c.pil_link_ranges(self._p, lo, hi, len(ranges))

    RAM_START, RAM_END = 0x100, 0xAFF  # the ATmega32U4's 2.5 KB of SRAM
    PAINT = 0xA5

    def _paint(self) -> None:
        """Fill the SRAM above the variables with a pattern: what the stack overwrites of it
        is the stack's high-water mark (stack_used)."""
        n = self.RAM_END + 1 - self._bss_end
        self._c.pil_ram(self._p, self._bss_end, bytes([self.PAINT]) * n, n, 1)

    def stack_used(self) -> int:
        """Bytes of SRAM the stack has reached so far (from the top down)."""
        n = self.RAM_END + 1 - self._bss_end
        buf = ctypes.create_string_buffer(n)
        self._c.pil_ram(self._p, self._bss_end, buf, n, 0)
        raw = buf.raw
        k = 0
        while k < n and raw[k] == self.PAINT:
            k += 1
        return n - k

    @property
    def stack_free(self) -> int:
        """SRAM between the variables and the deepest the stack has been."""
        return self.RAM_END + 1 - self._bss_end - self.stack_used()

    def close(self) -> None:
        if self._p:
            self._c.pil_free(self._p)
            self._p = None

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:
            pass

    @property
    def cycles(self) -> int:
        return self._c.pil_cycles(self._p)

    def step(self, cycles: int, encoder: int) -> None:
        state = self._c.pil_step(self._p, cycles, encoder)
        if state in (CPU_DONE, CPU_CRASHED):
            raise PilError(f"the firmware stopped (simavr state {state}) at cycle {self.cycles}")

    def pins(self) -> Pins:
        self._c.pil_pins(self._p, ctypes.byref(self._in1), ctypes.byref(self._in2),
                         ctypes.byref(self._duty))
        d = self._duty.value / 65535.0
        return Pins(self._in1.value, self._in2.value, round(d * 255), d)

    def accel(self, x: int, y: int, z: int) -> None:
        self._c.pil_accel(self._p, x, y, z)

    def gyro(self, x: int, y: int, z: int) -> None:
        self._c.pil_gyro(self._p, x, y, z)

    def mag(self, x: int, z: int, y: int) -> None:
        self._c.pil_mag(self._p, x, z, y)

    def chip_register(self, chip: int, reg: int) -> int:
        return self._c.pil_chip_reg(self._p, chip, reg)

    @property
    def unknown_addresses(self) -> int:
        """TWI transactions to an address no emulated chip answers."""
        return self._c.pil_unknown_addr_count(self._p)

    @property
    def twi_bytes(self) -> int:
        return self._c.pil_twi_bytes(self._p)

    def write(self, data: bytes) -> int:
        return self._c.pil_uart_write(self._p, data, len(data))

    def read(self) -> bytes:
        n = self._c.pil_uart_read(self._p, self._buf, len(self._buf))
        return self._buf.raw[:n]

    @property
    def rx_pending(self) -> int:
        return self._c.pil_uart_pending(self._p)

    def set_rx_rate(self, bytes_per_s: float) -> None:
        self._c.pil_set_rx_gap(self._p, max(1, round(F_CPU / bytes_per_s)))

    def eeprom(self) -> bytes:
        buf = ctypes.create_string_buffer(EEPROM_SIZE)
        self._c.pil_eeprom_get(self._p, buf, EEPROM_SIZE)
        return buf.raw

    def set_eeprom(self, image: bytes) -> None:
        if len(image) != EEPROM_SIZE:
            raise PilError(f"an EEPROM image is {EEPROM_SIZE} bytes, not {len(image)}")
        self._c.pil_eeprom_set(self._p, image, EEPROM_SIZE)

    def power_cycle(self) -> None:
        self._c.pil_reset(self._p)

    @property
    def encoder(self) -> int:
        return self._c.pil_encoder(self._p)

    def profile(self, on: bool) -> dict[int, int]:
        """Start (on) or stop profiling; the cycles counted since the last call, by byte
        address of the instruction."""
        buf = (ctypes.c_uint32 * 16384)()
        self._c.pil_profile(self._p, 1 if on else 0, buf)
        return {2 * i: v for i, v in enumerate(buf) if v}

    def clear_work(self) -> None:
        """Forget the periods and the protocol work counted so far."""
        self._c.pil_work_clear(self._p)

    def work(self) -> list[tuple[int, int, int]]:
        """(control, protocol, link driver) cycles of each control period finished since the
        last call; the link driver's are part of the other two."""
        n = 1 << 16
        w = (ctypes.c_uint32 * n)()
        p = (ctypes.c_uint32 * n)()
        k = (ctypes.c_uint32 * n)()
        got = self._c.pil_work(self._p, w, p, k, n)
        return [(w[i], p[i], k[i]) for i in range(got)]
