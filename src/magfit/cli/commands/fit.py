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
import sys

from magfit.cli.common import field_choice, fmt_vec, options, read_recording
from magfit.cli.exitcodes import EXIT_FAILED, EXIT_OK
from magfit.core.calibration import Calibration
from magfit.core.files import message_text
from magfit.methods.calibrate import calibrate
from magfit.methods.online.streaming import Progress, reporting

__all__ = ["run", "summary"]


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

    Exit code: 0 when the fit succeeded, 1 when it ran but ``success`` is false.
    """
    rec = read_recording(args.data, args, args.time_range)
    choice = field_choice(args, rec.unit, args.field_strength)
    with _progress_reporting(args.progress):
        cal, quality = calibrate(
            rec,
            args.method,
            choice,
            target_deg=args.target_deg,
            options=options(args.option),
        )
    written = bool(args.output) and cal.success
    if written:
        cal.to_json(args.output)
    elif args.output:
        print(
            f"magfit: the fit failed: {message_text(args.output)} not written",
            file=sys.stderr,
        )
    if args.json:
        sys.stdout.write(cal.to_json())
    else:
        print(summary(cal))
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
        if written and args.output != "-":
            print(f"wrote {message_text(args.output)}")
    return EXIT_OK if cal.success else EXIT_FAILED
