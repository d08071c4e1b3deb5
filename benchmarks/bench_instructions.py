"""Instructions per simulated second of one headless bike, and of a 40 × 40 gain map on the
batch simulator, counted by valgrind's callgrind.

A count, not a time: repeatable for the same code and inputs whatever else the machine
does, so two trees (this one and a worktree of an older commit) compare in one run on a
loaded machine. Each case runs twice, for a short and a long duration; the difference over
the difference in simulated time leaves the start-up (imports, the boot's calibration) out.

    .venv/bin/python benchmarks/bench_instructions.py [--tree DIR ...] [--seconds 5]

Needs valgrind (Debian's package). Each tree is run with its own sources first on the
path (PYTHONPATH=DIR) and this interpreter.
"""

from __future__ import annotations

import argparse
import re
import subprocess
import sys
import tempfile
from pathlib import Path

CASES = {"default (pid_wheel, complementary)": ["bike"],
         "lqr, dcm": ["bike", "controller.kind=lqr", "estimator.kind=dcm"],
         "40 x 40 map, ideal sensors": ["map", "ideal"],
         "40 x 40 map, noisy sensors": ["map", "noisy"]}

RUN = """
import sys
from app.core.params import LabParams, with_assignments
seconds, kind, rest = float(sys.argv[1]), sys.argv[2], sys.argv[3:]
if kind == "bike":
    from app.core import simbike
    make = getattr(simbike.SimBike, "from_params", None) or simbike.SimBike
    bike = make(with_assignments(LabParams(), rest), seed=1, lean_deg=2.0)
    assert not simbike.run(bike, seconds).fell
else:  # a Kp x Kd map: 1,600 bikes, 3 degrees, a push at 0.2 s
    from app.core.sweep import Axis, grid_params, run_batch
    ps = grid_params(LabParams(), Axis.parse("controller.kp_nm_rad=0:6:40"),
                     Axis.parse("controller.kd_nm_s_rad=0:0.6:40"))
    run_batch(ps, seconds, 3.0, [(0.2, 0.03)], sensors=rest[0])
"""


def instructions(tree: Path, seconds: float, sets: list[str]) -> int:
    env = {"PYTHONPATH": str(tree), "PATH": "/usr/bin:/bin",
           # one BLAS thread: idle worker threads would spin uncounted work
           "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
    with tempfile.TemporaryDirectory() as tmp:
        script = Path(tmp) / "run.py"
        script.write_text(RUN)
        out = Path(tmp) / "cg.out"
        # Once without valgrind first: a module whose byte code is stale is compiled (and
        # its .pyc written) by the first run only, which would count it once.
        subprocess.run([sys.executable, str(script), "0.01", *sets], cwd=tree, env=env,
                       capture_output=True, check=True)
        done = subprocess.run(
            ["valgrind", "--tool=callgrind", f"--callgrind-out-file={out}", sys.executable,
             str(script), str(seconds), *sets],
            cwd=tree, env=env, capture_output=True, text=True, check=True)
    m = re.search(r"Collected : (\d+)", done.stderr)
    if not m:
        raise SystemExit(f"no instruction count from valgrind:\n{done.stderr[-2000:]}")
    return int(m.group(1))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tree", action="append", type=Path,
                    help="a source tree to measure (repeatable; default: this one)")
    ap.add_argument("--seconds", type=float, default=5.0,
                    help="simulated seconds counted for one bike (a map counts 1 s)")
    args = ap.parse_args()
    trees = args.tree or [Path(__file__).resolve().parents[1]]
    print(f"instructions per simulated second (callgrind, {args.seconds:g} s counted):")
    base: dict[str, float] = {}
    for tree in trees:
        for name, sets in CASES.items():
            span = args.seconds if sets[0] == "bike" else 1.0  # a map: 1,600 bikes for 1 s
            short = instructions(tree, 0.3, sets)
            long = instructions(tree, 0.3 + span, sets)
            per_s = (long - short) / span
            ratio = f"  ({per_s / base[name] - 1:+.1%} against the first tree)" if name in base else ""
            base.setdefault(name, per_s)
            print(f"  {tree}  {name:36s} {per_s / 1e6:8.2f} M{ratio}")


if __name__ == "__main__":
    main()
