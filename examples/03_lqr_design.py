"""03 · LQR on the reference model.

Linearise the roll-plane model about upright, pick Bryson weights (the lean, rate, wheel
speed and torque you will tolerate), solve the Riccati equation, and look at the gains and
closed-loop poles. Then fly the gains on the simulated bike and push it.

Run:  PYTHONPATH=. python examples/03_lqr_design.py
"""

from __future__ import annotations

import math

import numpy as np

from app.core.params import LabParams, with_assignments
from app.core.simbike import SimBike, run
from control.lqr import bryson, closed_loop_poles, lqr
from sim.params import BikeParams
from sim.reference import linear_model


def main() -> None:
    bike = BikeParams()
    a, b = linear_model(bike)
    print("open-loop poles:", np.round(np.linalg.eigvals(a).real, 2))
    q, r = bryson([math.radians(3.0), 0.5, 100.0], 0.1)
    k = lqr(a, b, q, r)
    print("gains τ = −K·[θ, θ̇, φ̇]:", np.round(-k[0], 4))
    print("closed-loop poles:", np.round(closed_loop_poles(a, b, k).real, 2))

    p = with_assignments(LabParams(), ["controller.kind=lqr"])
    s = run(SimBike.from_params(p, seed=0), 5.0, pushes=[(1.0, 0.05)])
    print(f"LQR after a 0.05 N·s push: fell={s.fell}, max lean {s.max_abs_lean_deg:.2f}°, "
          f"settled in {s.settle_time_s} s")


if __name__ == "__main__":
    main()
