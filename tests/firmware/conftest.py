"""Build the firmware core for the host once per session; import the PIL harness and the
vector generator by path (neither firmware/ nor tests/ is a package)."""

from __future__ import annotations

import importlib.util
import shutil
import subprocess
import sys
from pathlib import Path
from types import ModuleType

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


def _load_by_path(name: str, path: Path) -> ModuleType:
    """The module at ``path``, imported once under ``name``."""
    if name not in sys.modules:
        spec = importlib.util.spec_from_file_location(name, path)
        assert spec is not None and spec.loader is not None, path
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        spec.loader.exec_module(module)
    return sys.modules[name]


def load_vectors_module() -> ModuleType:
    """tests/vectors/gen_vectors.py."""
    return _load_by_path("bikelab_gen_vectors", ROOT / "tests" / "vectors" / "gen_vectors.py")


def load_pil() -> ModuleType:
    """firmware/pil/pil.py, the processor-in-the-loop harness."""
    return _load_by_path("bikelab_pil", FIRMWARE / "pil" / "pil.py")
