"""The OpenAPI conformance run's size and time: schemathesis over a real server.

Starts a lab on a free loopback port (the teacher's token required, loopback not trusted,
as the test does), runs schemathesis with the test's settings (every check; the examples,
coverage, fuzzing and stateful phases; a fixed seed; ``--max-examples`` per operation)
``--runs`` times, and prints each run's case count, failures and wall time, then the
median time. The suite's run is ``tests/app/web/test_openapi_conformance.py``.

    .venv/bin/python benchmarks/bench_conformance.py --runs 3
"""

from __future__ import annotations

import argparse
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "tests")]

from conftest import start_live_server  # noqa: E402

TOKEN = "Zq8-tR4v_Lm2xW9pKc7Nd3Yh"
ST = Path(sys.executable).with_name("st")
CONFIG = ROOT / "tests" / "app" / "web" / "schemathesis.toml"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=1)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--max-examples", type=int, default=20)
    args = ap.parse_args()
    times = []
    for i in range(args.runs):
        srv = start_live_server(token=TOKEN, trust_loopback=False)
        try:
            with tempfile.TemporaryDirectory() as tmp:
                cmd = [str(ST), "--config-file", str(CONFIG), "run", f"{srv.url}/openapi.json",
                       "--checks", "all", "--phases", "examples,coverage,fuzzing,stateful",
                       "--seed", str(args.seed), "--max-examples", str(args.max_examples),
                       "--workers", "1", "--header", f"Authorization: Bearer {TOKEN}",
                       "--no-color", "--request-timeout", "30"]
                t0 = time.monotonic()
                done = subprocess.run(cmd, capture_output=True, text=True, cwd=tmp)
                elapsed = time.monotonic() - t0
        finally:
            srv.stop()
        out = done.stdout + done.stderr
        cases = re.search(r"(\d+) generated", out)
        failures = re.search(r"(\d+) found (\d+) unique failures", out)
        times.append(elapsed)
        print(f"run {i + 1}: {cases.group(1) if cases else '?'} cases, "
              f"{failures.group(2) if failures else 0} failures, exit {done.returncode}, "
              f"{elapsed:.1f} s")
    print(f"median {statistics.median(times):.1f} s over {args.runs} run(s) "
          f"(seed {args.seed}, {args.max_examples} examples per operation and phase)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
