"""Build the firmware core for the host once per session."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
FIRMWARE = ROOT / "firmware"


@pytest.fixture(scope="session")
def core_host(tmp_path_factory) -> Path:
    if shutil.which("g++") is None:
        pytest.fail("g++ is needed to build the firmware's core on the host "
                    "(python3 dev.py test installs the toolchain)")
    build = tmp_path_factory.mktemp("host")
    subprocess.run(["make", "-s", "-C", str(FIRMWARE / "host"), f"BUILD={build}"], check=True,
                   capture_output=True, text=True)
    return build / "core_host"


@pytest.fixture(scope="session")
def run_script(core_host):
    """Feed a script to the host core; its output lines."""

    def run(lines: list[str]) -> list[str]:
        out = subprocess.run([str(core_host)], input="\n".join(lines) + "\n",
                             capture_output=True, text=True, check=True, timeout=60)
        return out.stdout.splitlines()

    return run


def load_vectors_module():
    """tests/vectors/gen_vectors.py, imported by path (tests/ is not a package)."""
    import importlib.util
    import sys

    name = "bikelab_gen_vectors"
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, ROOT / "tests" / "vectors" / "gen_vectors.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module
