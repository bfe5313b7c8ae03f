r"""Command line: ``magfit COMMAND ...`` (contract in ``DESIGN.md`` "Command line").

argparse only: each command has an ``_add_<name>`` function that declares its arguments
and a ``_run_<name>`` function that calls the library and prints. No computation here.
Exit codes: 0 success; 1 the fit ran but ``success`` is false; 2 bad usage or bad input
(one line on stderr; a traceback only with ``--debug``).
"""

from __future__ import annotations

import argparse
import json
import sys
import warnings
from collections.abc import Sequence
from typing import Any

import numpy as np

from . import __version__
from .errors import MagfitError, MagfitWarning

EXIT_OK, EXIT_FAILED, EXIT_USAGE = 0, 1, 2


class _Parser(argparse.ArgumentParser):
    """ArgumentParser whose usage errors are one line and exit code 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(EXIT_USAGE, f"magfit: error: {message}\n")


# ---------------------------------------------------------------------- shared helpers
def _print_json(doc: Any) -> None:
    sys.stdout.write(json.dumps(doc, indent=2, allow_nan=False) + "\n")


def _parse_option(text: str) -> tuple[str, Any]:
    """``KEY=VALUE`` with VALUE parsed as JSON when possible (true, 3, 0.5, "x")."""
    if "=" not in text:
        raise MagfitError(f"--option expects KEY=VALUE, got {text!r}")
    key, raw = text.split("=", 1)
    key = key.strip()
    if not key:
        raise MagfitError(f"--option expects KEY=VALUE, got {text!r}")
    lowered = raw.strip().lower()
    if lowered in ("true", "false"):
        return key, lowered == "true"
    try:
        return key, json.loads(raw)
    except json.JSONDecodeError:
        return key, raw


def _options(pairs: Sequence[str] | None) -> dict[str, Any]:
    return dict(_parse_option(p) for p in (pairs or []))


def _add_column_args(p: argparse.ArgumentParser, *, acc: bool = True) -> None:
    p.add_argument("--mag-columns", metavar="X,Y,Z", help="magnetometer columns (mx,my,mz)")
    if acc:
        p.add_argument("--acc-columns", metavar="X,Y,Z", help="accelerometer columns (ax,ay,az)")
    p.add_argument("--unit", help="unit label of the magnetometer data (uT, mG, G, nT, LSB)")


def _read(path: str, args: argparse.Namespace, time_range: str | None = None):
    from .io import read_csv

    return read_csv(
        path,
        mag_columns=getattr(args, "mag_columns", None),
        acc_columns=getattr(args, "acc_columns", None),
        unit=getattr(args, "unit", None),
        time_range=time_range,
    )


def _fmt_vec(v: np.ndarray) -> str:
    return "[" + ", ".join(f"{x: .6g}" for x in v) + "]"


# ---------------------------------------------------------------------- methods
def _add_methods(sub) -> None:
    p = sub.add_parser("methods", help="list the calibration methods")
    p.add_argument("--json", action="store_true", help="print JSON")


def _run_methods(args: argparse.Namespace) -> int:
    from .registry import describe

    rows = describe()
    if args.json:
        _print_json({"methods": rows})
        return EXIT_OK
    width = max(len(r["name"]) for r in rows)
    for r in rows:
        alias = f" (alias of {r['alias_of']})" if r["alias_of"] else ""
        print(f"{r['name']:<{width}}  {r['summary']}{alias}")
    return EXIT_OK


# ---------------------------------------------------------------------- fit
def _add_fit(sub) -> None:
    p = sub.add_parser("fit", help="fit a calibration to a recording")
    p.add_argument("data", help="CSV file (plain or .gz)")
    p.add_argument("--method", default="quadric", help="method key or alias (default quadric)")
    p.add_argument("--option", action="append", metavar="KEY=VALUE", help="method option")
    p.add_argument("--field-strength", type=float, default=1.0, help="target |m| (default 1)")
    p.add_argument("--inclination", type=float, help="magnetic inclination, degrees")
    p.add_argument("--time-range", metavar="A:B", help="seconds of the t column")
    p.add_argument("-o", "--output", metavar="CAL.json", help="write the calibration JSON")
    p.add_argument("--json", action="store_true", help="print the calibration JSON")
    _add_column_args(p)


def _summary(cal) -> str:
    lines = [
        f"method          {cal.method}"
        + (f" (alias {cal.diagnostics['alias']})" if "alias" in cal.diagnostics else ""),
        f"success         {'yes' if cal.success else 'NO'}"
        + (f" - {cal.message}" if cal.message else ""),
        f"samples         {cal.n_samples}",
        f"offset          {_fmt_vec(cal.hard_iron_offset)}"
        + (f" {cal.unit}" if cal.unit else ""),
        f"matrix ({cal.frame})",
    ]
    lines += ["                " + _fmt_vec(row) for row in cal.soft_iron_matrix]
    lines.append(f"field strength  {cal.field_strength:.6g}")
    lines.append(f"residual rms    {cal.residual_rms:.4g}")
    return "\n".join(lines)


def _run_fit(args: argparse.Namespace) -> int:
    from .registry import fit

    rec = _read(args.data, args, args.time_range)
    inclination = None if args.inclination is None else np.deg2rad(args.inclination)
    cal = fit(
        rec,
        args.method,
        field_strength=args.field_strength,
        inclination=inclination,
        **_options(args.option),
    )
    if args.output:
        cal.to_json(args.output)
    if args.json:
        sys.stdout.write(cal.to_json())
    else:
        print(_summary(cal))
        if args.output:
            print(f"wrote {args.output}")
    return EXIT_OK if cal.success else EXIT_FAILED


# ---------------------------------------------------------------------- apply
def _add_apply(sub) -> None:
    p = sub.add_parser("apply", help="apply a calibration to a recording")
    p.add_argument("calibration", metavar="CAL.json")
    p.add_argument("data", help="CSV file (plain or .gz)")
    p.add_argument("-o", "--output", required=True, metavar="OUT.csv")
    p.add_argument("--mag-columns", metavar="X,Y,Z", help="magnetometer columns (mx,my,mz)")
    p.add_argument("--unit", help="unit label of the data (checked against the calibration)")


def _run_apply(args: argparse.Namespace) -> int:
    from .io import apply_to_csv
    from .model import Calibration

    cal = Calibration.from_json(args.calibration)
    n = apply_to_csv(cal, args.data, args.output, mag_columns=args.mag_columns, unit=args.unit)
    print(f"wrote {n} rows to {args.output}", file=sys.stderr)
    return EXIT_OK


# ---------------------------------------------------------------------- main
_COMMANDS = {
    "methods": (_add_methods, _run_methods),
    "fit": (_add_fit, _run_fit),
    "apply": (_add_apply, _run_apply),
}


def build_parser() -> argparse.ArgumentParser:
    """The ``magfit`` argument parser with every registered command."""
    parser = _Parser(
        prog="magfit",
        description="Magnetometer calibration and heading-accuracy evaluation.",
    )
    parser.add_argument("--version", action="version", version=f"magfit {__version__}")
    parser.add_argument("--debug", action="store_true", help="show tracebacks")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for add, _ in _COMMANDS.values():
        add(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help(sys.stderr)
        return EXIT_USAGE
    _, run = _COMMANDS[args.command]
    with warnings.catch_warnings():
        warnings.simplefilter("always", MagfitWarning)
        warnings.showwarning = _show_warning
        try:
            return run(args)
        except MagfitError as exc:
            if args.debug:
                raise
            print(f"magfit: error: {exc}", file=sys.stderr)
            return EXIT_USAGE
        except KeyboardInterrupt:
            print("magfit: interrupted", file=sys.stderr)
            return 130
        except Exception as exc:  # pragma: no cover - the safety net of a CLI
            if args.debug:
                raise
            print(
                f"magfit: internal error: {type(exc).__name__}: {exc} (rerun with --debug)",
                file=sys.stderr,
            )
            return EXIT_USAGE


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    print(f"magfit: warning: {message}", file=sys.stderr)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
