r"""``magfit fit``: fit a calibration to a recording, judge it and print or write it.

:func:`magfit.methods.calibrate.calibrate` fits, then
:func:`magfit.analysis.diagnostics.judge` stores the quality verdict under
``diagnostics["quality"]`` and fails the result on a hard failure (the library's
:func:`magfit.fit` stays cheap and does not assess).

A failed fit (exit 1) never writes ``-o``: an existing calibration there stays as it was
(docs/inputs.md "Outputs"); ``--json`` still prints the failed result.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import sys

from magfit.analysis.diagnostics import Quality
from magfit.cli.common import field_choice, fmt_vec, options, read_recordings
from magfit.cli.exitcodes import EXIT_FAILED, EXIT_OK
from magfit.core.calibration import Calibration
from magfit.core.errors import InputError
from magfit.core.files import message_text
from magfit.core.recording import Recording
from magfit.methods.calibrate import calibrate
from magfit.methods.online.streaming import Progress, reporting

__all__ = ["finish", "run", "summary"]


def summary(cal: Calibration) -> str:
    r"""The human-readable result: method, success, samples, offset, matrix, residual.

    Parameters
    ----------
    cal : Calibration

    Returns
    -------
    str
        Several lines, without a trailing newline.
    """
    lines = [
        f"method          {cal.method}"
        + (f" (alias {cal.diagnostics['alias']})" if "alias" in cal.diagnostics else ""),
        f"success         {'yes' if cal.success else 'NO'}"
        + (f" - {cal.message}" if cal.message else ""),
        f"samples         {cal.n_samples}",
        f"offset          {fmt_vec(cal.hard_iron_offset)}" + (f" {cal.unit}" if cal.unit else ""),
        f"matrix ({cal.frame})",
    ]
    lines += ["                " + fmt_vec(row) for row in cal.soft_iron_matrix]
    lines.append(f"field strength  {cal.field_strength:.6g}")
    lines.append(f"residual rms    {cal.residual_rms:.4g}")
    device = cal.diagnostics.get("device")
    if device:
        lines.append(
            f"device          id {device.get('id')} instance {device.get('instance')} "
            f"({device.get('source') or 'log'})"
        )
    report = cal.diagnostics.get("compensation", {})
    terms = {t["column"]: t for t in report.get("terms", [])}
    for k in cal.interference:
        percent = terms.get(k.column, {}).get("percent_of_field_at_full", float("nan"))
        lines.append(
            f"interference    {k.column}: {fmt_vec(k.vector)} {k.unit}, delay "
            f"{1e3 * k.delay_s:.1f} ms, {percent:.3g} % of the field at full {k.source}"
        )
    if report.get("delay_at_bound"):
        low, high = report["delay_search_s"]
        lines.append(
            f"compensation    the delay is at the end of the search ({1e3 * low:g} to "
            f"{1e3 * high:g} ms): the true one may lie beyond it"
        )
    if "correlated_residual_reduction" in report:
        lines.append(
            f"compensation    {report['source']}-correlated residual reduced by "
            f"{100 * report['correlated_residual_reduction']:.3g} %"
        )
    return "\n".join(lines)


def _print_progress(p: Progress) -> None:
    """One ``--progress`` line of an online method on stderr."""
    unit = f" {p.unit}" if p.unit else ""
    print(
        f"magfit: {p.method} {p.n_seen:>{len(str(p.n_total))}}/{p.n_total}  offset "
        f"{fmt_vec(p.hard_iron_offset)}{unit}  residual {p.residual_rms:.4g}",
        file=sys.stderr,
        flush=True,
    )


def _progress_reporting(enabled: bool) -> contextlib.AbstractContextManager:
    """``--progress``: the online methods call :func:`_print_progress` (stderr only)."""
    if not enabled:
        return contextlib.nullcontext()
    return reporting(_print_progress)


def run(args: argparse.Namespace) -> int:
    r"""Fit, assess, then print the summary (or ``--json``) and write ``-o``.

    With ``--instance all`` every compass of a drone log is fitted: one summary each, a
    JSON array for ``--json``, and ``-o`` written once per compass (``{instance}`` in the
    name is replaced by its number). Exit code: 0 when every fit succeeded, 1 when one ran
    but ``success`` is false.
    """
    recs = read_recordings(args.data, args, args.time_range)
    many = getattr(args, "instance", None) == "all"
    if many and args.output and "{instance}" not in args.output:
        raise InputError("--instance all writes one file per compass: put {instance} in -o")
    docs, codes = [], []
    for rec in recs:
        output = args.output
        if many and output:
            output = output.replace("{instance}", str(int(rec.extra.get("instance", 0))))
        cal, code = _fit_one(rec, args, output, quiet=args.json)
        docs.append(cal.to_dict())
        codes.append(code)
    if args.json:
        doc = docs if many else docs[0]
        sys.stdout.write(json.dumps(doc, indent=2, allow_nan=False) + "\n")
    return max(codes)


def _fit_one(rec: Recording, args: argparse.Namespace, output: str | None, quiet: bool):
    """Fit, judge, write ``output``, print the summary; (calibration, exit code)."""
    choice = field_choice(args, rec.unit, args.field_strength)
    with _progress_reporting(args.progress):
        cal, quality = calibrate(
            rec,
            args.method,
            choice,
            target_deg=args.target_deg,
            compensate=args.compensate,
            options=options(args.option),
        )
    return cal, finish(cal, quality, output, quiet=quiet)


def finish(cal: Calibration, quality: Quality | None, output: str | None, *, quiet: bool) -> int:
    r"""Write ``output`` if the fit succeeded; print the summary and quality unless ``quiet``.

    Shared by ``fit`` and ``live``. ``quality`` is ``None`` when no assessment ran.
    Returns the exit code: 0 when ``cal.success``, else 1.
    """
    written = bool(output) and cal.success
    if written:
        cal.to_json(output)
    elif output:
        print(
            f"magfit: the fit failed: {message_text(output)} not written",
            file=sys.stderr,
        )
    if not quiet:
        print(summary(cal))
        if quality is not None:
            print(
                f"quality         {quality.verdict}"
                + (f" ({'; '.join(quality.reasons)})" if quality.reasons else "")
            )
            print(
                f"predicted error {quality.predicted_heading_error_deg:.2f} deg heading RMSE "
                f"(random attitudes; target {quality.target_deg:g} deg)"
            )
            for tip in quality.advice:
                print(f"advice          {tip}")
        if written and output != "-":
            print(f"wrote {message_text(output)}")
    return EXIT_OK if cal.success else EXIT_FAILED
