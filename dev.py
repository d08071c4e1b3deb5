#!/usr/bin/env python3
"""The two commands of Bike Lab's quick start, each doing its own set-up.

    python3 dev.py serve [bikelab serve options]   start the dashboard
    python3 dev.py test  [pytest options]          ruff, mypy, then the whole test suite

Both create ./.venv on first use and install the project into it (again whenever
pyproject.toml changes). ``test`` also installs, with apt-get when run as root, the Debian
packages the tests drive: chromium (browser tests) and the AVR toolchain (firmware build).
Needs only Python ≥ 3.11 to start.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent
VENV = ROOT / ".venv"
BIN = VENV / ("Scripts" if os.name == "nt" else "bin")
PY = BIN / ("python.exe" if os.name == "nt" else "python")
DEBIAN_TEST_PACKAGES = {
    "/usr/bin/chromium": "chromium",
    "/usr/bin/avr-gcc": "gcc-avr",
    "/usr/lib/avr/include/avr/io.h": "avr-libc",
    "/usr/share/arduino/hardware/arduino/avr/cores/arduino/Arduino.h": "arduino-core-avr",
    "/usr/bin/simavr": "simavr",
    "/usr/include/simavr/sim_avr.h": "libsimavr-dev",
}


def say(msg: str) -> None:
    print(f"[dev] {msg}", flush=True)


def run(cmd: list[str], **kw) -> None:
    subprocess.run(cmd, check=True, **kw)


def ensure_venv(extras: str) -> None:
    if sys.version_info < (3, 11):  # noqa: UP036 - dev.py runs on whatever python3 is
        sys.exit(f"Bike Lab needs Python 3.11 or newer; this is {sys.version.split()[0]}")
    if not PY.exists():
        say(f"creating {VENV}")
        run([sys.executable, "-m", "venv", str(VENV)])
    stamp = VENV / f".installed-{extras or 'base'}"
    digest = hashlib.sha256((ROOT / "pyproject.toml").read_bytes()).hexdigest()
    if stamp.exists() and stamp.read_text() == digest:
        return
    say(f"installing Bike Lab{f' [{extras}]' if extras else ''} into .venv")
    run([str(PY), "-m", "pip", "install", "-q", "--upgrade", "pip"])
    target = f".[{extras}]" if extras else "."
    run([str(PY), "-m", "pip", "install", "-q", "-e", target], cwd=ROOT)
    stamp.write_text(digest)


def ensure_debian_packages() -> None:
    missing = sorted({pkg for path, pkg in DEBIAN_TEST_PACKAGES.items() if not Path(path).exists()})
    if not missing:
        return
    if shutil.which("apt-get") and os.geteuid() == 0:
        say(f"installing Debian packages: {' '.join(missing)}")
        env = dict(os.environ, DEBIAN_FRONTEND="noninteractive")
        run(["apt-get", "update", "-qq"], env=env)
        run(["apt-get", "install", "-y", "-qq", *missing], env=env, stdout=subprocess.DEVNULL)
    else:
        sys.exit("the tests need these Debian packages: " + " ".join(missing)
                 + "\ninstall them with: sudo apt-get install -y " + " ".join(missing))


def main(argv: list[str]) -> int:
    if not argv or argv[0] not in ("serve", "test"):
        print(__doc__)
        return 2
    command, rest = argv[0], argv[1:]
    if command == "serve":
        ensure_venv("")
        return subprocess.call([str(BIN / "bikelab"), "serve", *rest], cwd=ROOT)
    ensure_venv("test")
    ensure_debian_packages()
    say("ruff check")
    run([str(BIN / "ruff"), "check", "."], cwd=ROOT)
    say("mypy")  # what it checks, and how strictly: pyproject.toml's [tool.mypy]
    run([str(BIN / "mypy")], cwd=ROOT)
    say("pytest")
    return subprocess.call([str(PY), "-m", "pytest", *rest], cwd=ROOT)


if __name__ == "__main__":
    try:
        sys.exit(main(sys.argv[1:]))
    except subprocess.CalledProcessError as exc:
        sys.exit(f"[dev] failed: {' '.join(map(str, exc.cmd))} (exit {exc.returncode})")
    except KeyboardInterrupt:
        sys.exit(130)
