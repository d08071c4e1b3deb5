"""05 · Driving a running lab from a notebook: a Kp sweep with a push each.

The lab's HTTP API through its small client (``app.client.Lab``): for five lean gains Kp,
set the gain, stand the bike up, push it, collect the telemetry and print the largest
lean each gain allowed (and plot the runs, if matplotlib is installed). Just above
m·g·l the push leans the bike furthest; well above it, the motor's torque limit rather
than Kp sets how far the same push leans it.

Run against a lab you started (``bikelab serve``; on the host itself no token is needed):
    PYTHONPATH=. python examples/05_notebook_kp_sweep.py http://127.0.0.1:8000 [--token T]
Without a URL it starts a lab of its own on a free loopback port for the sweep.
In a notebook, the same lines work cell by cell.
"""

from __future__ import annotations

import argparse
import contextlib
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from pathlib import Path

from app.client import Lab, LabError, peak_abs

KPS = (0.7, 1.0, 1.5, 3.0, 5.0)  # N·m/rad; m·g·l of the default bike is about 0.63
PUSH_NS = 0.06
RUN_S = 2.0


@contextlib.contextmanager
def own_lab() -> Iterator[str]:
    """A lab on a free loopback port, for as long as the sweep runs."""
    import httpx
    import uvicorn

    from app.web.lifecycle import Lab as LabServer
    from app.web.lifecycle import free_port
    from app.web.main import create_app

    port = free_port()
    server = uvicorn.Server(uvicorn.Config(create_app(LabServer()), host="127.0.0.1", port=port,
                                           log_level="warning", ws_per_message_deflate=False))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    url = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        with contextlib.suppress(httpx.HTTPError):
            if httpx.get(f"{url}/api/health", timeout=1).status_code == 200:
                break
        time.sleep(0.1)
    try:
        yield url
    finally:
        server.should_exit = True
        thread.join(10)


def sweep(lab: Lab) -> list[tuple[float, float, bool, object]]:
    results = []
    lab.resume()
    for kp in KPS:
        lab.set(controller__kp_nm_rad=kp)
        lab.reset(lean_deg=0.0)
        time.sleep(0.2)
        lab.push(PUSH_NS)
        time.sleep(RUN_S)
        run = lab.telemetry(seconds=RUN_S)
        lean = run["lean_deg"] if hasattr(run, "columns") else [r["lean_deg"] for r in run]
        fell = bool(max(run["fallen"]) if hasattr(run, "columns") else max(r["fallen"] for r in run))
        results.append((kp, peak_abs(lean), fell, run))
    return results


def plot(results, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    for kp, _, _, run in results:
        t = run["t_s"] if hasattr(run, "columns") else [r["t_s"] for r in run]
        lean = run["lean_deg"] if hasattr(run, "columns") else [r["lean_deg"] for r in run]
        ax.plot(list(t), list(lean), label=f"Kp = {kp:g} N·m/rad")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("lean (°)")
    ax.set_title(f"A {PUSH_NS:g} N·s push at each Kp")
    ax.legend()
    fig.savefig(path, dpi=100, bbox_inches="tight")


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("url", nargs="?", help="a running lab (default: start one here)")
    ap.add_argument("--token", help="the teacher's token, if the lab asks for it")
    ap.add_argument("--png", default=str(Path(tempfile.gettempdir()) / "bikelab_kp_sweep.png"),
                    help="where to draw the runs, if matplotlib is installed (default: the "
                    "temporary folder)")
    args = ap.parse_args(argv)
    with contextlib.ExitStack() as stack:
        url = args.url or stack.enter_context(own_lab())
        lab = stack.enter_context(Lab(url, token=args.token))
        before = lab.params()["controller"]["kp_nm_rad"]
        try:
            results = sweep(lab)
        except LabError as exc:
            print(f"the lab refused: {exc}", file=sys.stderr)
            return 1
        finally:
            with contextlib.suppress(LabError):
                lab.set(controller__kp_nm_rad=before)
    print(f"push {PUSH_NS:g} N·s, {RUN_S:g} s each")
    print(f"{'Kp (N·m/rad)':>13} {'peak lean (°)':>14}  fate")
    for kp, peak, fell, _ in results:
        print(f"{kp:>13g} {peak:>14.2f}  {'fell' if fell else 'stood'}")
    try:
        plot(results, Path(args.png))
        print(f"plotted: {args.png}")
    except ImportError:
        pass
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
