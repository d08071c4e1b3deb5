"""Many bikes at once: batch runs, gain maps, the largest push, their pictures.

Wiring only: the body is sim/batch.py's ``BatchPlant``, the brain control/batch.py's
``BatchBrain``, meeting at the hardware interface as the scalar bike's do; the metrics
are app/core/metrics.py's; the closed-loop analysis the pictures draw is
app/core/analysis.py. Split by role:

| module      | role                                                                         |
|-------------|------------------------------------------------------------------------------|
| batch.py    | one batch: plant and brain from parameter sets, the boot, ``run_batch``, ``max_push`` |
| grid.py     | ``Axis``, ``grid_params``, ``sweep``, ``SweepResult``, the CSV                |
| pictures.py | heat maps and the poles' picture (matplotlib)                                 |

The rest of app/ imports the names below from ``app.core.sweep``.
"""

from app.core.sweep.batch import (
    METRICS,
    PUSH_CEILING_NS,
    SENSORS,
    BatchMetrics,
    SweepError,
    batch_plant,
    boot_calibrations,
    max_push,
    run_batch,
)
from app.core.sweep.grid import (
    MAX_CELLS,
    Axis,
    SweepResult,
    cell_params,
    flat_value,
    grid_params,
    sweep,
    write_csv,
)
from app.core.sweep.pictures import (
    MapPicture,
    axis_label,
    map_picture,
    metric_label,
    poles_picture,
    render_png,
)

__all__ = [
    "MAX_CELLS", "METRICS", "PUSH_CEILING_NS", "SENSORS", "Axis", "BatchMetrics", "MapPicture",
    "SweepError", "SweepResult", "axis_label", "batch_plant", "boot_calibrations", "cell_params",
    "flat_value", "grid_params", "map_picture", "max_push", "metric_label", "poles_picture",
    "render_png", "run_batch", "sweep", "write_csv",
]
