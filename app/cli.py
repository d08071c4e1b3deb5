"""The ``bikelab`` command line.

    bikelab serve      the dashboard (FastAPI + viser) on one URL
    bikelab simulate   a headless run, as fast as it goes, with a JSON summary
    bikelab params     the whole parameter set and the derived quantities, as JSON
    bikelab fakebot    the simulated robot behind the serial protocol
    bikelab sweep      a map of a metric over one or two parameters (batch simulator)
    bikelab pil        the firmware's own binary on an emulated board, against the simulated bike

A bad flag or value gets a one-line message on stderr and exit status 2.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import sys
from collections.abc import Callable, Iterator, Sequence
from typing import NoReturn

from app.core.actions import Push, Reset, bounds
from app.core.params import LabParams, ParamError, fields, flatten, with_assignments


class UsageError(Exception):
    """A bad command line: reported in one line, exit status 2."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:  # one line, not argparse's usage dump
        raise UsageError(f"{self.prog}: {message}")


def _finite(kind: type, lo: float | None = None, hi: float | None = None):
    def convert(text: str):
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a {kind.__name__}") from None
        if isinstance(value, float) and not math.isfinite(value):
            raise argparse.ArgumentTypeError(f"{text!r} is not a finite number")
        if (lo is not None and value < lo) or (hi is not None and value > hi):
            raise argparse.ArgumentTypeError(f"{text} is outside {lo}..{hi}")
        return value
    convert.__name__ = kind.__name__
    return convert


def _push(text: str) -> tuple[float, float]:
    try:
        t_text, j_text = text.split(":", 1)
        t, j = float(t_text), float(j_text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"{text!r}: expected TIME_S:IMPULSE_NS, e.g. 2.0:0.02") from None
    lo, hi = bounds(Push, "impulse_ns")
    if not (math.isfinite(t) and math.isfinite(j)) or t < 0 or not lo <= j <= hi:
        raise argparse.ArgumentTypeError(
            f"{text!r}: time must be >= 0 and the impulse {lo:g} to {hi:g} N·s, both finite")
    return t, j


def _choices(name: str) -> tuple[str, ...]:
    return next(f.choices for f in fields() if f.name == name)


def build_parser() -> argparse.ArgumentParser:
    ap = _Parser(prog="bikelab", description="Bike Lab: learn balance control on a "
                 "reaction-wheel bicycle robot, simulated or real.")
    sub = ap.add_subparsers(dest="command", required=True, parser_class=_Parser)

    p = sub.add_parser("params", help="print every parameter and the derived quantities")
    p.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                   help="change a parameter first (repeatable)")

    s = sub.add_parser("simulate", help="run headless as fast as possible")
    s.add_argument("--duration", type=_finite(float, 0.005, 3600.0), default=10.0, metavar="S",
                   help="simulated seconds (default 10)")
    s.add_argument("--lean0-deg", type=_finite(float, *bounds(Reset, "lean_deg")), default=3.0, metavar="D",
                   help="starting lean in degrees, positive to the left (default 3)")
    s.add_argument("--controller", choices=_choices("controller.kind"),
                   help="balance law (default: the parameter set's, pid_wheel)")
    s.add_argument("--estimator", choices=_choices("estimator.kind"),
                   help="lean estimator (default: complementary)")
    s.add_argument("--push", type=_push, action="append", default=[], metavar="T:IMPULSE_NS",
                   help="a shove at time T of IMPULSE N·s at the axle, sign = direction")
    s.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                   help="any parameter by its dotted name (repeatable)")
    s.add_argument("--seed", type=_finite(int, 0, 2**63 - 1), default=0,
                   help="random seed for sensor noise (default 0)")
    s.add_argument("--csv", metavar="FILE", help="write one row per control period")

    v = sub.add_parser("serve", help="start the dashboard")
    v.add_argument("--host", help="address to bind (default 127.0.0.1; env BIKELAB_HOST)")
    v.add_argument("--port", type=_finite(int, 1, 65535),
                   help="HTTP port (default 8000; env BIKELAB_PORT)")
    v.add_argument("--viser-port", type=_finite(int, 0, 65535),
                   help="loopback port for the 3D scene's own server (default: any free)")
    v.add_argument("--mode", choices=("shared", "per_student"),
                   help="one bike for all, or a bike per browser (env BIKELAB_MODE)")
    v.add_argument("--max-sessions", type=_finite(int, 1, 500),
                   help="refuse new bikes past this many (env BIKELAB_MAX_SESSIONS)")
    v.add_argument("--sim-process", action=argparse.BooleanOptionalAction, default=None,
                   help="step the bikes in a process of their own (default: on for "
                   "per_student; env BIKELAB_SIM_PROCESS)")
    v.add_argument("--idle-timeout-s", type=_finite(float, 10, 86400),
                   help="forget an unseen student's bike after this long")
    v.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                   help="starting parameters (repeatable)")

    try:
        from app.robot.fakebot import add_fakebot_parser
    except ImportError:
        pass
    else:
        add_fakebot_parser(sub)
    from app.cli_sweep import add_sweep_parser

    add_sweep_parser(sub, UsageError, _finite, _push, _params)
    pil = _pil_cli()
    if pil is not None:
        q = sub.add_parser("pil", help="the firmware's own binary on an emulated ATmega32U4, "
                           "balancing the simulated bike (docs/firmware.md)")
        pil.configure_parser(q, _finite, _push)
        q.set_defaults(func=cmd_pil)
    return ap


def _pil_cli():
    """firmware/pil/cli.py, loaded by path (firmware/ ships with the source tree only)."""
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "firmware" / "pil" / "cli.py"
    if not path.exists():
        return None
    name = "bikelab_pil_cli"
    if name not in sys.modules:
        spec = importlib.util.spec_from_file_location(name, path)
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        spec.loader.exec_module(module)
    return sys.modules[name]


def cmd_pil(args: argparse.Namespace) -> int:
    return _pil_cli().run_from_args(args, _params(args.set), UsageError)


def _params(assignments: Sequence[str], extra: Sequence[str] = ()) -> LabParams:
    return with_assignments(LabParams(), [*extra, *assignments])


def cmd_params(args: argparse.Namespace) -> int:
    p = _params(args.set)
    out = flatten(p.model_dump())
    out["derived"] = p.derived()
    print(json.dumps(out, indent=2, ensure_ascii=False))
    return 0


@contextlib.contextmanager
def csv_rows(path: str | None, prog: str,
             error: type[Exception] = UsageError) -> Iterator[Callable[..., None] | None]:
    """A headless run's ``--csv FILE``: an ``on_record`` writing each row to FILE, closed
    when the block ends (None without a FILE); a FILE that cannot be written raises
    ``error`` (the caller's usage error) naming it."""
    from app.core.row import csv_recorder

    if not path:
        yield None
        return
    try:
        handle = open(path, "w", newline="")  # noqa: SIM115 - closed by the with below
    except OSError as exc:
        raise error(f"{prog}: cannot write {path}: {exc.strerror}") from None
    with handle:
        yield csv_recorder(handle)


def cmd_simulate(args: argparse.Namespace) -> int:
    from app.core.simbike import SimBike, run

    extra = []
    if args.controller:
        extra.append(f"controller.kind={args.controller}")
    if args.estimator:
        extra.append(f"estimator.kind={args.estimator}")
    params = _params(args.set, extra)
    bike = SimBike.from_params(params, seed=args.seed, lean_deg=args.lean0_deg)
    with csv_rows(args.csv, "bikelab simulate") as on_record:
        summary = run(bike, args.duration, args.push, on_record=on_record)
    print(json.dumps(summary.as_dict(), indent=2))
    return 0


def cmd_serve(args: argparse.Namespace) -> int:
    from pydantic import ValidationError

    from app.web.serving import serve
    from app.web.settings import Settings, SettingsError

    overrides = {k: v for k, v in {
        "host": args.host, "port": args.port, "viser_port": args.viser_port, "mode": args.mode,
        "max_sessions": args.max_sessions, "idle_timeout_s": args.idle_timeout_s,
        "sim_process": args.sim_process,
    }.items() if v is not None}
    try:
        settings = Settings(**overrides)
        settings, generated = settings.checked()
    except ValidationError as exc:
        err = exc.errors()[0]
        raise UsageError(f"bikelab serve: {'.'.join(map(str, err['loc']))}: {err['msg']}") from None
    except SettingsError as exc:
        raise UsageError(f"bikelab serve: {exc}") from None
    return serve(settings, params=_params(args.set), token_generated=generated)


COMMANDS = {"params": cmd_params, "simulate": cmd_simulate, "serve": cmd_serve}


def main(argv: Sequence[str] | None = None) -> int:
    try:
        args = build_parser().parse_args(argv)
        handler = COMMANDS.get(args.command) or args.func
        return handler(args)
    except UsageError as exc:
        print(exc, file=sys.stderr)
        return 2
    except ParamError as exc:
        print(f"bikelab: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
