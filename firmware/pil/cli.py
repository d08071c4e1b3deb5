"""``bikelab pil``: the firmware's binary on the emulated board, against the simulated body.

    bikelab pil [--duration S] [--lean0-deg D] [--push T:J] [--set N=V] [--seed N] [--csv F]
        headless, as fast as the emulator goes: the same JSON summary and CSV as
        `bikelab simulate`, plus a "pil" entry (emulator speed, cycle budget, boot time)
    bikelab pil --pty | --tcp PORT [--eeprom FILE]
        the emulated robot on a pseudo-terminal or a TCP port, paced in real time: connect
        `bikelab serve` (robot link) or any host to the path or socket://127.0.0.1:PORT
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent


def _pil():
    """firmware/pil/pil.py, loaded by path (firmware/ is not an installed package)."""
    import importlib.util

    name = "bikelab_pil"
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, HERE / "pil.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


def configure_parser(p: argparse.ArgumentParser, finite, push) -> argparse.ArgumentParser:
    p.add_argument("--duration", type=finite(float, 0.005, 3600.0), default=10.0, metavar="S",
                   help="simulated seconds (default 10)")
    p.add_argument("--lean0-deg", type=finite(float, -89.0, 89.0), default=3.0, metavar="D",
                   help="starting lean in degrees, positive to the left (default 3)")
    p.add_argument("--push", type=push, action="append", default=[], metavar="T:IMPULSE_NS",
                   help="a shove at time T of IMPULSE N·s at the axle, sign = direction")
    p.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                   help="any parameter by its dotted name (repeatable); the firmware's own are "
                   "sent to it with SET")
    p.add_argument("--seed", type=finite(int, 0, 2**31 - 1), default=0,
                   help="random seed for sensor noise (default 0)")
    p.add_argument("--csv", metavar="FILE", help="write one row per control period")
    link = p.add_mutually_exclusive_group()
    link.add_argument("--pty", action="store_true",
                      help="serve the emulated robot on a pseudo-terminal, in real time")
    link.add_argument("--tcp", type=finite(int, 0, 65535), metavar="PORT",
                      help="serve the emulated robot on TCP PORT (0 = any free), in real time")
    p.add_argument("--host", default="127.0.0.1", help="address to bind with --tcp")
    p.add_argument("--eeprom", type=Path, metavar="FILE",
                   help="the robot's EEPROM image (1024 bytes): read at start if it exists, "
                   "written when it changes (served) or at the end (headless)")
    return p


def run_from_args(args: argparse.Namespace, params, usage_error) -> int:
    pil = _pil()
    image = None
    if args.eeprom and args.eeprom.exists():
        image = args.eeprom.read_bytes()
        if len(image) != 1024:
            raise usage_error(f"bikelab pil: {args.eeprom} is {len(image)} bytes, not an "
                              "EEPROM image of 1024")
    try:
        serving = args.pty or args.tcp is not None
        bike = pil.PilBike(params, seed=args.seed, lean_deg=args.lean0_deg, eeprom=image,
                           telemetry_hz=0 if serving else 100.0, keep_raw=serving)
    except pil.PilError as exc:
        raise usage_error(f"bikelab pil: {exc}") from None
    try:
        if args.pty or args.tcp is not None:
            return _serve(bike, args, pil, usage_error)
        return _headless(bike, args, usage_error)
    finally:
        bike.close()


def _headless(bike, args, usage_error) -> int:
    from app.cli import csv_rows
    from app.core.simbike import run

    with csv_rows(args.csv, "bikelab pil", usage_error) as on_record:
        summary = run(bike, args.duration, args.push, on_record=on_record)
    if args.eeprom:
        try:
            args.eeprom.write_bytes(bike.board.eeprom())
        except OSError as exc:
            raise usage_error(f"bikelab pil: cannot write {args.eeprom}: {exc.strerror}") from None
    out = summary.as_dict()
    out["pil"] = {
        "elf": str(bike.elf),
        "speed_sim_s_per_wall_s": round(bike.speed, 3),
        "boot_s": round(bike.boot_s, 3),
        "cycle_budget": bike.budget.summary(),
        "events": [f"{t:.3f} {e}" for t, e in bike.events],
    }
    print(json.dumps(out, indent=2))
    return 0


RESTAND_AFTER_S = 2.0


def _serve(bike, args, pil, usage_error) -> int:
    from app.robot.fakebot.transports import Pty, Tcp

    try:
        link = Pty() if args.pty else Tcp(args.host, args.tcp)
    except OSError as exc:
        raise usage_error(f"bikelab pil: cannot open the port: {exc.strerror or exc}") from None
    saved = bike.board.eeprom()
    print(f"pil: serving the emulated robot on {link.url}", flush=True)
    fallen_since: list[float | None] = [None]

    def period() -> bool:
        nonlocal saved
        link.poll_connect()  # a new client replaces the old one; the board runs on
        data = link.read()
        if data:
            bike.board.write(data)
        out = bike.take_raw()
        if out:
            link.write(out)
        plant = bike.plant
        if plant.fallen:
            if fallen_since[0] is None:
                fallen_since[0] = plant.t_s
            elif plant.t_s - fallen_since[0] > RESTAND_AFTER_S:
                plant.reset(0.0)  # someone stands it up again
                fallen_since[0] = None
        if args.eeprom:
            image = bike.board.eeprom()
            if image != saved:
                tmp = args.eeprom.with_suffix(".tmp")
                tmp.write_bytes(image)
                tmp.replace(args.eeprom)
                saved = image
        return True

    if args.eeprom and not args.eeprom.exists():
        args.eeprom.write_bytes(saved)
    try:
        pil.real_time(bike, period)
    except KeyboardInterrupt:
        pass
    finally:
        link.close()
        time.sleep(0)
    return 0
