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

from magfit.core.errors import MagfitError, MagfitWarning
from magfit.core.version import __version__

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
    from magfit.io.tables import read_any

    return read_any(
        path,
        mag_columns=getattr(args, "mag_columns", None),
        acc_columns=getattr(args, "acc_columns", None),
        unit=getattr(args, "unit", None),
        time_range=time_range,
        mag_topic=getattr(args, "mag_topic", None),
        imu_topic=getattr(args, "imu_topic", None),
        instance=getattr(args, "mag_instance", 0),
    )


def _add_log_args(p: argparse.ArgumentParser) -> None:
    """Options for ROS bags and PX4 ULog inputs (read through ``magfit.io.read_any``)."""
    g = p.add_argument_group("ROS bags and PX4 ULog")
    g.add_argument("--mag-topic", help="sensor_msgs/MagneticField topic (default: the only one)")
    g.add_argument("--imu-topic", help="sensor_msgs/Imu topic (default: the only one, if any)")
    g.add_argument(
        "--mag-instance", type=int, default=0, metavar="N", help="ULog sensor_mag instance"
    )


def _add_field_args(p: argparse.ArgumentParser, *, true_north: bool = False) -> None:
    """``--lat/--lon/--alt/--date`` (World Magnetic Model), optionally ``--true-north``."""
    g = p.add_argument_group("local field from the World Magnetic Model (needs magfit[wmm])")
    g.add_argument("--lat", type=float, metavar="DEG", help="geodetic latitude, degrees north")
    g.add_argument("--lon", type=float, metavar="DEG", help="longitude, degrees east")
    g.add_argument("--alt", type=float, metavar="KM", help="height above WGS-84, km (default 0)")
    g.add_argument("--date", metavar="YYYY-MM-DD", help="date of the recording (default today)")
    if true_north:
        g.add_argument(
            "--true-north",
            action="store_true",
            help="add the model's declination: headings relative to true north",
        )


def _field_choice(args: argparse.Namespace, unit: str | None, field_strength=None):
    """The field strength/inclination from explicit options and the WMM; note on stderr."""
    from magfit.attitude.field import choose_field

    choice = choose_field(
        lat=getattr(args, "lat", None),
        lon=getattr(args, "lon", None),
        alt_km=getattr(args, "alt", None),
        date=getattr(args, "date", None),
        unit=unit,
        field_strength=field_strength,
        inclination_deg=getattr(args, "inclination", None),
    )
    if choice.note:
        print(f"magfit: {choice.note}", file=sys.stderr)
    return choice


def _fmt_vec(v: np.ndarray) -> str:
    return "[" + ", ".join(f"{x: .6g}" for x in v) + "]"


# ---------------------------------------------------------------------- methods
def _add_methods(sub) -> None:
    p = sub.add_parser("methods", help="list the calibration methods")
    p.add_argument("--json", action="store_true", help="print JSON")


def _run_methods(args: argparse.Namespace) -> int:
    from magfit.methods.registry import describe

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
    p.add_argument("data", help="CSV (plain or .gz), ROS bag (.bag, folder, .db3, .mcap), .ulg")
    p.add_argument("--method", default="quadric", help="method key or alias (default quadric)")
    p.add_argument("--option", action="append", metavar="KEY=VALUE", help="method option")
    p.add_argument(
        "--field-strength",
        type=float,
        help="target |m| in the data's unit (default 1, or the WMM's with --lat/--lon)",
    )
    p.add_argument("--inclination", type=float, help="magnetic inclination, degrees")
    p.add_argument("--time-range", metavar="A:B", help="seconds of the t column")
    p.add_argument("-o", "--output", metavar="CAL.json", help="write the calibration JSON")
    p.add_argument("--json", action="store_true", help="print the calibration JSON")
    p.add_argument(
        "--progress",
        action="store_true",
        help="online methods (ekf, rls): print the running offset and residual to stderr",
    )
    _add_column_args(p)
    _add_field_args(p)
    _add_log_args(p)


def _summary(cal) -> str:
    lines = [
        f"method          {cal.method}"
        + (f" (alias {cal.diagnostics['alias']})" if "alias" in cal.diagnostics else ""),
        f"success         {'yes' if cal.success else 'NO'}"
        + (f" - {cal.message}" if cal.message else ""),
        f"samples         {cal.n_samples}",
        f"offset          {_fmt_vec(cal.hard_iron_offset)}" + (f" {cal.unit}" if cal.unit else ""),
        f"matrix ({cal.frame})",
    ]
    lines += ["                " + _fmt_vec(row) for row in cal.soft_iron_matrix]
    lines.append(f"field strength  {cal.field_strength:.6g}")
    lines.append(f"residual rms    {cal.residual_rms:.4g}")
    return "\n".join(lines)


def _print_progress(p) -> None:
    unit = f" {p.unit}" if p.unit else ""
    print(
        f"magfit: {p.method} {p.n_seen:>{len(str(p.n_total))}}/{p.n_total}  offset "
        f"{_fmt_vec(p.hard_iron_offset)}{unit}  residual {p.residual_rms:.4g}",
        file=sys.stderr,
        flush=True,
    )


def _progress_reporting(enabled: bool):
    """``--progress``: the online methods call :func:`_print_progress` (stderr only)."""
    import contextlib

    if not enabled:
        return contextlib.nullcontext()
    from magfit.methods.online.streaming import reporting

    return reporting(_print_progress)


def _run_fit(args: argparse.Namespace) -> int:
    from magfit.methods.registry import fit

    rec = _read(args.data, args, args.time_range)
    choice = _field_choice(args, rec.unit, args.field_strength)
    with _progress_reporting(args.progress):
        cal = fit(
            rec,
            args.method,
            field_strength=choice.field_strength,
            inclination=choice.inclination,
            **_options(args.option),
        )
    from magfit.analysis.diagnostics import assess

    quality = assess(cal, rec, inclination=choice.inclination)
    cal.diagnostics["quality"] = quality.to_dict()
    if args.output:
        cal.to_json(args.output)
    if args.json:
        sys.stdout.write(cal.to_json())
    else:
        print(_summary(cal))
        print(
            f"quality         {quality.verdict}"
            + (f" ({'; '.join(quality.reasons)})" if quality.reasons else "")
        )
        for tip in quality.advice:
            print(f"advice          {tip}")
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
    from magfit.core.calibration import Calibration
    from magfit.io.tables import apply_to_csv

    cal = Calibration.from_json(args.calibration)
    n = apply_to_csv(cal, args.data, args.output, mag_columns=args.mag_columns, unit=args.unit)
    print(f"wrote {n} rows to {args.output}", file=sys.stderr)
    return EXIT_OK


# ---------------------------------------------------------------------- evaluate
def _add_world_args(p: argparse.ArgumentParser) -> None:
    """The evaluation conventions: reference world frame, forward axis, gravity sign."""
    p.add_argument("--world", choices=("enu", "ned"), default="enu", help="reference world frame")
    p.add_argument("--forward", choices=("x", "y", "z"), default="x", help="body forward axis")
    p.add_argument(
        "--gravity-sign",
        action="store_const",
        const=-1.0,
        default=1.0,
        help="the accelerometer reports gravity (+g on the down axis), not specific force",
    )


def _add_evaluate(sub) -> None:
    p = sub.add_parser(
        "evaluate",
        help="heading/azimuth RMSE of a calibration on test recordings",
        description="Heading (tilt from the accelerometer) and azimuth (tilt from the "
        "reference quaternion) RMSE after removing the circular-mean offset. Give 'none' "
        "as CAL.json to evaluate the raw data.",
    )
    p.add_argument("calibration", metavar="CAL.json", help="calibration JSON, or 'none'")
    p.add_argument("tests", nargs="+", metavar="TEST", help="CSV files with a reference")
    _add_world_args(p)
    p.add_argument("--time-range", metavar="A:B", help="seconds of the t column")
    p.add_argument("--static-only", action="store_true", help="quasi-static rows only")
    _add_field_args(p, true_north=True)
    p.add_argument("--json", action="store_true", help="print JSON")


def _run_evaluate(args: argparse.Namespace) -> int:
    from magfit.analysis.evaluate import evaluate_files

    cal = None if args.calibration.lower() == "none" else args.calibration
    declination = None
    if args.true_north:
        choice = _field_choice(args, None)
        if choice.declination_deg is None:
            raise MagfitError("--true-north needs --lat and --lon (for the declination)")
        declination = np.deg2rad(choice.declination_deg)
    doc = evaluate_files(
        cal,
        args.tests,
        world=args.world,
        forward=args.forward,
        time_range=args.time_range,
        static_only=args.static_only,
        gravity_sign=args.gravity_sign,
        declination=declination,
    )
    if args.json:
        _print_json(doc)
        return EXIT_OK

    def deg(x):
        return "   n/a" if x is None else f"{x:6.2f}"

    print(f"{'file':<40} {'samples':>8} {'heading':>8} {'azimuth':>8} {'offset':>8}")
    for f in doc["files"]:
        print(
            f"{f['path'][-40:]:<40} {f['n_samples']:>8d}   {deg(f['heading_rmse_deg'])}"
            f"   {deg(f['azimuth_rmse_deg'])}   {deg(f['heading_offset_deg'])}"
        )
    print("RMSE and offset in degrees; offset = circular mean removed (heading metric)")
    return EXIT_OK


# ---------------------------------------------------------------------- compare
def _add_compare(sub) -> None:
    p = sub.add_parser(
        "compare",
        help="fit several methods on one recording, compare heading errors on others",
        description="Fit every method on CALIB and report heading and azimuth RMSE on "
        "each TEST (needs qw,qx,qy,qz), with rows for the raw data ('before') and, with "
        "--baseline-offset-columns, the device's own offsets ('device'). Default methods: "
        "all registered keys except 'de', plus the paper aliases with their own options. "
        "Failed fits are listed with their messages; exit code 1 only when every fit failed.",
    )
    p.add_argument("calib", metavar="CALIB", help="calibration recording (CSV or .gz)")
    p.add_argument("tests", nargs="+", metavar="TEST", help="test recordings with a reference")
    p.add_argument("--methods", metavar="M1,M2,...", help="method keys or aliases")
    _add_world_args(p)
    p.add_argument("--fit-range", metavar="A:B", help="seconds of t in CALIB to fit on")
    p.add_argument("--test-range", metavar="A:B", help="seconds of t in each TEST to evaluate")
    p.add_argument("--static-only", action="store_true", help="evaluate quasi-static rows only")
    p.add_argument(
        "--baseline-offset-columns",
        metavar="X,Y,Z",
        help="per-row offset columns of the device's own calibration in the TEST files",
    )
    p.add_argument("--unit", help="unit label of the magnetometer data (uT, mG, G, nT, LSB)")
    p.add_argument(
        "--metric",
        choices=("both", "heading", "azimuth"),
        default="both",
        help="columns of the table (default both)",
    )
    p.add_argument("--json", action="store_true", help="print JSON")
    _add_field_args(p)


def _run_compare(args: argparse.Namespace) -> int:
    from magfit.studies.compare import compare

    choice = _field_choice(args, args.unit)
    result = compare(
        args.calib,
        args.tests,
        methods=args.methods,
        world=args.world,
        forward=args.forward,
        fit_range=args.fit_range,
        test_range=args.test_range,
        static_only=args.static_only,
        gravity_sign=args.gravity_sign,
        baseline_offset_columns=args.baseline_offset_columns,
        unit=args.unit,
        field_strength=choice.field_strength,
        show_progress=False if args.json else None,
    )
    if args.json:
        _print_json(result.to_dict())
    else:
        print(result.table(metric=args.metric))
    fitted = [r for r in result.results if r.key is not None]
    return EXIT_FAILED if fitted and not any(r.success for r in fitted) else EXIT_OK


# ---------------------------------------------------------------------- simulate
def _add_simulate(sub) -> None:
    from magfit.studies.simulate import SCENARIOS

    names = ", ".join(SCENARIOS)
    p = sub.add_parser(
        "simulate",
        help="write a simulated scenario (CSV files and a truth JSON)",
        description=f"Scenarios: {names}. Writes PREFIX_<part>.csv and PREFIX_truth.json.",
    )
    p.add_argument(
        "scenario", choices=tuple(SCENARIOS), metavar="SCENARIO", help="one of the names above"
    )
    p.add_argument("-o", "--output", required=True, metavar="PREFIX", help="output prefix")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")


def _run_simulate(args: argparse.Namespace) -> int:
    from magfit.studies.simulate import write_scenario

    for path in write_scenario(args.scenario, args.output, seed=args.seed):
        print(f"wrote {path}")
    return EXIT_OK


# ---------------------------------------------------------------------- reproduce
def _add_reproduce(sub) -> None:
    p = sub.add_parser(
        "reproduce",
        help="re-run the paper's Table 2 and planar experiment on simulation",
    )
    p.add_argument("--quick", action="store_true", help="few runs, for a quick look (< 30 s)")
    p.add_argument("--runs", type=int, help="Monte-Carlo runs (default 10, --quick 3)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--methods", metavar="M1,M2,...", help="extra methods beyond A..Dp")
    p.add_argument("--json", action="store_true", help="print JSON")


def _run_reproduce(args: argparse.Namespace) -> int:
    from magfit.studies.reproduce import format_report, reproduce

    bar = None
    if not args.json and sys.stderr.isatty():
        from tqdm import tqdm

        bar = tqdm(total=1, unit="run", file=sys.stderr, leave=False, desc="reproduce")

    def progress(done: int, total: int) -> None:
        bar.total = total
        bar.n = done
        bar.refresh()

    try:
        result = reproduce(
            quick=args.quick,
            runs=args.runs,
            seed=args.seed,
            methods=args.methods,
            progress=progress if bar is not None else None,
        )
    finally:
        if bar is not None:
            bar.close()
    if args.json:
        _print_json(result)
    else:
        print(format_report(result))
    return EXIT_OK


# ---------------------------------------------------------------------- export
def _add_export(sub) -> None:
    from magfit.outputs.export import FORMATS

    p = sub.add_parser(
        "export",
        help="write a calibration for firmware or another tool",
        description="Formats: json (magfit's own), c-header (C99 header with an apply "
        "function), fusion (x-io Fusion softIronMatrix/hardIronOffset), ardupilot "
        "(.parm COMPASS_OFS/DIA/ODI/SCALE, milligauss), px4 (.params CAL_MAGn_*, gauss), "
        "matlab (magcal A, b: C = (D - b) A), ros (ROS 2 parameter YAML, tesla).",
    )
    p.add_argument("calibration", metavar="CAL.json")
    p.add_argument("--format", required=True, choices=FORMATS, help="target format")
    p.add_argument("-o", "--output", metavar="FILE", help="write here (default stdout)")
    p.add_argument(
        "--approximate",
        action="store_true",
        help="ardupilot/px4: export the symmetric part of a rotated ('aligned') matrix",
    )
    p.add_argument(
        "--field-strength",
        type=float,
        help="ardupilot/px4: local field in the calibration's unit (scales the output)",
    )
    p.add_argument("--name", default="magfit_cal", help="c-header: C identifier prefix")
    p.add_argument(
        "--instance", type=int, default=0, help="ardupilot/px4: compass index (default 0)"
    )


def _run_export(args: argparse.Namespace) -> int:
    from magfit.core.calibration import Calibration
    from magfit.outputs.export import write_export

    text = write_export(
        Calibration.from_json(args.calibration),
        args.format,
        args.output,
        approximate=args.approximate,
        field_strength=args.field_strength,
        name=args.name,
        instance=args.instance,
    )
    if args.output:
        print(f"wrote {args.output}", file=sys.stderr)
    else:
        sys.stdout.write(text)
    return EXIT_OK


# ---------------------------------------------------------------------- field
def _add_field(sub) -> None:
    p = sub.add_parser("field", help="the local geomagnetic field (World Magnetic Model)")
    p.add_argument("--lat", type=float, required=True, help="geodetic latitude, degrees north")
    p.add_argument("--lon", type=float, required=True, help="longitude, degrees east")
    p.add_argument("--alt", type=float, default=0.0, metavar="KM", help="height, km (WGS-84)")
    p.add_argument("--date", metavar="YYYY-MM-DD", help="date (default today, UTC)")
    p.add_argument("--json", action="store_true", help="print JSON")


def _run_field(args: argparse.Namespace) -> int:
    from magfit.attitude.field import earth_field

    e = earth_field(args.lat, args.lon, args.alt, args.date)
    if args.json:
        _print_json(e.to_dict())
        return EXIT_OK
    print(f"model           {e.model} ({e.decimal_year:.3f})")
    print(f"location        {e.latitude_deg:g}, {e.longitude_deg:g}, {e.altitude_km:g} km")
    print(
        f"field strength  {e.field_strength_nT:.1f} nT = {e.field_strength_nT / 1000:.3f} uT "
        f"= {e.field_strength_nT / 100:.1f} mG"
    )
    print(f"horizontal      {e.horizontal_nT:.1f} nT")
    print(f"inclination     {e.inclination_deg:.2f} deg (positive down)")
    print(f"declination     {e.declination_deg:.2f} deg (positive east)")
    return EXIT_OK


# ---------------------------------------------------------------------- report
def _add_report(sub) -> None:
    p = sub.add_parser(
        "report",
        help="write a self-contained HTML report (figures, diagnostics, verdict, tests)",
    )
    p.add_argument("calibration", metavar="CAL.json")
    p.add_argument("data", help="the recording the calibration was fitted on")
    p.add_argument("tests", nargs="*", metavar="TEST", help="test recordings with a reference")
    p.add_argument("-o", "--output", required=True, metavar="REPORT.html")
    _add_world_args(p)
    _add_column_args(p)


def _run_report(args: argparse.Namespace) -> int:
    from magfit.core.calibration import Calibration
    from magfit.outputs.report import write_report

    cal = Calibration.from_json(args.calibration)
    data = _read(args.data, args)
    tests = [_read(path, args) for path in args.tests]
    write_report(
        cal,
        data,
        args.output,
        tests,
        world=args.world,
        forward=args.forward,
        gravity_sign=args.gravity_sign,
    )
    print(f"wrote {args.output}", file=sys.stderr)
    return EXIT_OK


# ---------------------------------------------------------------------- main
_COMMANDS = {
    "methods": (_add_methods, _run_methods),
    "fit": (_add_fit, _run_fit),
    "apply": (_add_apply, _run_apply),
    "evaluate": (_add_evaluate, _run_evaluate),
    "simulate": (_add_simulate, _run_simulate),
    "reproduce": (_add_reproduce, _run_reproduce),
    "compare": (_add_compare, _run_compare),
    "export": (_add_export, _run_export),
    "field": (_add_field, _run_field),
    "report": (_add_report, _run_report),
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
