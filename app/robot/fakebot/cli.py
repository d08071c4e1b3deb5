"""``bikelab fakebot`` / ``python -m app.robot.fakebot``: the simulated robot on a
pseudo-terminal or a TCP port, with faults on request, until interrupted."""

from __future__ import annotations

import argparse
import contextlib
import math
import signal
import sys
import time
from pathlib import Path

from app.core.params import LabParams, ParamError, with_assignments
from app.robot.fakebot.bot import FakeBot
from app.robot.fakebot.faults import Faults

DESCRIPTION = "the simulated robot behind the serial protocol"

def _probability(text: str) -> float:
    try:
        p = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not 0.0 <= p <= 1.0:
        raise argparse.ArgumentTypeError(f"{text!r} is not a probability between 0 and 1")
    return p


def _seconds(text: str) -> float:
    try:
        s = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number of seconds") from None
    if not 0.0 <= s <= 60.0 or not math.isfinite(s):
        raise argparse.ArgumentTypeError(f"{text!r} must be between 0 and 60 s")
    return s


def configure_parser(p: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """The fakebot's flags, on a parser of the caller's."""
    p.add_argument("--tcp", metavar="PORT", type=int, default=None,
                   help="serve on TCP PORT (0 = any free port) instead of a pseudo-terminal")
    p.add_argument("--host", default="127.0.0.1", help="address to bind with --tcp")
    p.add_argument("--seed", type=int, default=0, help="random seed of the simulated body")
    p.add_argument("--lean", type=float, default=0.0, metavar="DEG", help="starting lean")
    p.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                   help="a body parameter, e.g. bike.imu_offset_deg=1 (repeatable)")
    p.add_argument("--eeprom", type=Path, default=None, metavar="FILE",
                   help="keep the robot's EEPROM in this file across runs (the firmware's "
                        "1 KiB image: boot counter, values, calibration, CRC)")
    p.add_argument("--boot-s", type=_seconds, default=0.3, help="boot time before READY")
    p.add_argument("--drop-rx", type=_probability, default=0.0, help="lose host lines")
    p.add_argument("--drop-tx", type=_probability, default=0.0, help="lose robot lines")
    p.add_argument("--corrupt-rx", type=_probability, default=0.0, help="flip a bit in host lines")
    p.add_argument("--corrupt-tx", type=_probability, default=0.0,
                   help="flip a bit in robot lines")
    p.add_argument("--duplicate-tx", type=_probability, default=0.0, help="send replies twice")
    p.add_argument("--delay-tx", type=_seconds, default=0.0, metavar="S", help="hold replies back")
    p.add_argument("--reset-every", type=_seconds, default=0.0, metavar="S",
                   help="silently reset the robot every S seconds (0 = never); SIGUSR1 resets once")
    return p


def add_fakebot_parser(subparsers) -> argparse.ArgumentParser:
    """Register ``bikelab fakebot`` on an argparse subparsers object."""
    p = subparsers.add_parser("fakebot", help="the simulated robot behind the serial protocol",
                              description=DESCRIPTION)
    configure_parser(p)
    p.set_defaults(func=run_from_args)
    return p


def run_from_args(args: argparse.Namespace) -> int:
    try:
        body = with_assignments(LabParams(), args.set)
    except ParamError as exc:
        print(f"fakebot: {exc}", file=sys.stderr)
        return 2
    faults = Faults(args.drop_rx, args.drop_tx, args.corrupt_rx, args.corrupt_tx,
                    args.duplicate_tx, args.delay_tx, args.seed)
    try:
        bot = FakeBot(body, transport="pty" if args.tcp is None else "tcp", host=args.host,
                      port=args.tcp or 0, seed=args.seed, lean_deg=args.lean, faults=faults,
                      eeprom_path=args.eeprom, boot_s=args.boot_s)
    except OSError as exc:
        print(f"fakebot: cannot open the port: {exc}", file=sys.stderr)
        return 2
    except (ParamError, ValueError) as exc:
        print(f"fakebot: {exc}", file=sys.stderr)
        return 2
    with contextlib.suppress(ValueError):  # not the main thread: no signal
        signal.signal(signal.SIGUSR1, lambda *_: bot.reset(silent=True))
    print(f"fakebot: serving on {bot.url}", flush=True)
    bot.start()
    try:
        last_reset = time.monotonic()
        while True:
            time.sleep(0.1)
            if args.reset_every and time.monotonic() - last_reset > args.reset_every:
                bot.reset(silent=True)
                last_reset = time.monotonic()
    except KeyboardInterrupt:
        pass
    finally:
        bot.stop()
    return 0


def main(argv: list[str] | None = None) -> int:
    """``python -m app.robot.fakebot [flags]``."""
    parser = configure_parser(argparse.ArgumentParser(prog="bikelab fakebot",
                                                      description=DESCRIPTION))
    return run_from_args(parser.parse_args(argv))

