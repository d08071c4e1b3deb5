"""The robot link on a bad cable: connect and restore a preset through fakebot's faults.

    .venv/bin/python benchmarks/bench_lossy_link.py [--trials 20] [--loss 2,5,10,20]
                                                    [--delay-ms 20]

For each loss level p (per cent), ``--trials`` times, on a fresh fakebot (pseudo-terminal)
whose fault injection loses a fraction p of the lines each way, sends a fraction p of its
replies twice and holds every reply back ``--delay-ms``:

- **connect**: what the dashboard does first (``RobotClient.connect``: READY, the HELLO
  handshake, LIST, and a GET by index for each item the line lost), with the dashboard's
  client settings (0.3 s timeout, 3 retries); it succeeds when every one of the 28 values
  the host holds is the robot's;
- **restore**: a 28-value preset written with ``RobotClient.write_many`` (one transaction:
  BEGIN, a PUT per value, COMMIT, sent in one burst); it succeeds when the robot holds
  exactly the preset and the host shows exactly what the robot holds.

Printed: successes of the trials and the median and worst time of the successful ones.
Target: 20/20 of both at 20% loss.
"""

from __future__ import annotations

import argparse
import statistics
import time

from app.core.params import LabParams
from app.robot import protocol as proto
from app.robot.client import RobotClient, RobotError
from app.robot.fakebot import FakeBot, Faults
from app.robot.table import robot_fields


def preset() -> dict[str, float | int | str]:
    """Every value the robot holds, moved off its default (cut-off and re-arm both lowered
    below the default re-arm: one SET at a time would conflict halfway)."""
    out: dict[str, float | int | str] = {}
    for f in robot_fields():
        if f.kind == "choice":
            out[f.name] = f.choices[0] if f.default != f.choices[0] else f.choices[-1]
        elif f.kind == "int":
            out[f.name] = round(f.lo + (f.hi - f.lo) * 0.3)
        else:
            out[f.name] = f.lo + (f.hi - f.lo) * 0.37
    out["safety.tilt_cutoff_deg"] = 1.5
    out["safety.rearm_deg"] = 1.0
    return out


def trial(loss: float, delay_s: float, seed: int, wanted: dict) -> tuple[float | None, float | None]:
    faults = Faults(drop_rx=loss, drop_tx=loss, duplicate_tx=loss, delay_tx_s=delay_s, seed=seed)
    with FakeBot(LabParams(), transport="pty", boot_s=0.05, seed=seed, faults=faults) as bot:
        client = RobotClient(bot.url, timeout_s=0.3, retries=3)
        try:
            t0 = time.perf_counter()
            try:
                client.connect()
                t_connect: float | None = time.perf_counter() - t0
                truth = {f.name: bot.robot._wire_value(f) for f in bot.robot.table}
                if {n: v.text for n, v in client.values.items()} != truth:
                    t_connect = None
            except RobotError:
                return None, None
            t1 = time.perf_counter()
            try:
                results = client.write_many(wanted)
                t_restore: float | None = time.perf_counter() - t1
            except RobotError:
                return t_connect, None
            held = {f.name: bot.robot._wire_value(f) for f in bot.robot.table}
            expect = {n: (v if isinstance(v, str) else proto.fmt_num(
                v if isinstance(v, int) else proto.quantize(v))) for n, v in wanted.items()}
            ok = all(r.ok for r in results.values()) and held == expect and \
                {n: v.text for n, v in client.values.items()} == held
            return t_connect, t_restore if ok else None
        finally:
            client.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--trials", type=int, default=20)
    ap.add_argument("--loss", default="2,5,10,20", help="loss levels in per cent")
    ap.add_argument("--delay-ms", type=float, default=20.0)
    args = ap.parse_args()
    wanted = preset()
    print(f"{len(wanted)}-value preset; faults per level p: lines lost p each way, replies "
          f"duplicated p, every reply {args.delay_ms:g} ms late; {args.trials} trials")
    for level in (float(x) for x in args.loss.split(",")):
        conn, rest = [], []
        for k in range(args.trials):
            c, r = trial(level / 100, args.delay_ms / 1000, 1000 * int(level) + k, wanted)
            if c is not None:
                conn.append(c)
            if r is not None:
                rest.append(r)

        def fig(xs: list[float]) -> str:
            if not xs:
                return "-"
            return f"median {statistics.median(xs) * 1000:.0f} ms, max {max(xs) * 1000:.0f} ms"

        print(f"loss {level:g}%: connect {len(conn)}/{args.trials} ({fig(conn)}); "
              f"preset restore {len(rest)}/{args.trials} ({fig(rest)})", flush=True)


if __name__ == "__main__":
    main()
