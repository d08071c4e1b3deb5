"""04 · The whole (Kp, Kd) plane at once: where the default gains sit.

One gain at a time, a learner finds a boundary by falling over it. The batch simulator
runs a grid of bikes together (sim/batch.py for the body, control/batch.py for the
brain), each started at 3° and pushed 0.03 N·s at 1 s, and says for every cell whether
it stands. Then: how far the default gains are from the edges, the largest push the
default bike takes, the lowest Kp that balances this controller (not m·g·l: the Kd and
Kw terms move it), and the map as a PNG.

Run:  PYTHONPATH=. python examples/04_stability_map.py [map.png]
"""

from __future__ import annotations

import sys
import time

import numpy as np

from app.core.analysis import min_kp
from app.core.params import LabParams
from app.core.sweep import Axis, max_push, render_png, sweep


def main() -> None:
    p = LabParams()
    kp_axis = Axis.parse("controller.kp_nm_rad=0:6:32")
    kd_axis = Axis.parse("controller.kd_nm_s_rad=0:0.6:32")
    t0 = time.perf_counter()
    result = sweep(p, kp_axis, kd_axis, duration_s=4.0, lean0_deg=3.0, pushes=[(1.0, 0.03)])
    wall = time.perf_counter() - t0
    stands = result.metrics["survived"] > 0
    print(f"{kp_axis.n} × {kd_axis.n} bikes, 4 s each, in {wall:.1f} s: "
          f"{stands.mean():.0%} of the (Kp, Kd) plane stands\n")

    kp, kd = p.controller.kp_nm_rad, p.controller.kd_nm_s_rad
    ix = int(np.argmin(np.abs(kp_axis.values - kp)))
    iy = int(np.argmin(np.abs(kd_axis.values - kd)))
    print(f"default gains Kp = {kp} N·m/rad, Kd = {kd} N·m·s/rad: "
          f"{'stands' if stands[iy, ix] else 'falls'}")
    # How far to the edge along each axis, from the default's cell.
    row, col = stands[iy, :], stands[:, ix]
    left = ix - max((i for i in range(ix) if not row[i]), default=-1) - 1
    down = iy - max((i for i in range(iy) if not col[i]), default=-1) - 1
    step_kp = kp_axis.values[1] - kp_axis.values[0]
    step_kd = kd_axis.values[1] - kd_axis.values[0]
    print(f"  Kp can drop by about {left * step_kp:.2f} N·m/rad before it falls "
          f"(first fall near Kp = {kp - (left + 0.5) * step_kp:.2f})")
    print(f"  Kd can drop by about {down * step_kd:.3f} N·m·s/rad before it falls "
          f"(first fall near Kd = {kd - (down + 0.5) * step_kd:.3f})")

    mgl = p.bike.gravity_moment_nm
    print(f"\nm·g·l = {mgl:.3f} N·m/rad; the lowest Kp that balances {p.controller.kind} "
          f"with these Kd and Kw (linearised, at {p.controller.rate_hz} Hz): {min_kp(p):.3f}")
    j = max_push([p], 1.0, 4.0, 0.0)[0]
    print(f"largest push the default bike survives (from upright, at the axle): {j:.3f} N·s")

    if len(sys.argv) > 1:
        with open(sys.argv[1], "wb") as handle:
            render_png(result, "survived", handle)
        print(f"\nmap written to {sys.argv[1]}")
    else:
        print("\ngive a file name to write the map as a PNG")


if __name__ == "__main__":
    main()
