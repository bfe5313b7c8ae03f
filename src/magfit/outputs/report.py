r"""A self-contained HTML report of one calibration: figures, diagnostics, verdict, tests.

``magfit report CAL.json DATA [TEST ...] -o report.html`` calls :func:`write_report`.
The file has no external resources: figures are PNGs embedded as ``data:`` URIs, styles
are inline, there is no script. It is written atomically.
"""

from __future__ import annotations

import base64
import html
import math
import os
from collections.abc import Sequence
from datetime import datetime, timezone
from typing import Any

import numpy as np

from magfit.analysis.diagnostics import assess
from magfit.analysis.evaluate import evaluate
from magfit.core.calibration import Calibration
from magfit.core.files import atomic_write_text
from magfit.core.interference import remove_interference
from magfit.core.recording import Recording
from magfit.core.version import __version__
from magfit.outputs.plot import (
    figure_png,
    plot_clouds,
    plot_coverage,
    plot_heading_errors,
    plot_residuals,
)

__all__ = ["build_report", "cell_html", "figure_html", "page_start", "write_report"]

_CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Helvetica,Arial,sans-serif;margin:2em auto;
max-width:1150px;color:#1d2630;line-height:1.4}
h1{font-size:1.5em}h2{font-size:1.15em;margin-top:1.8em;border-bottom:1px solid #d5dbe1}
table{border-collapse:collapse;margin:.6em 0}td,th{border:1px solid #d5dbe1;padding:.25em .6em;
text-align:right;font-variant-numeric:tabular-nums}th{background:#f2f5f8}td.l,th.l{text-align:left}
img{max-width:100%;height:auto;border:1px solid #e5e9ed;margin:.4em 0}
.verdict{display:inline-block;padding:.2em .7em;border-radius:.3em;font-weight:600}
.good{background:#d8f3dc}.poor{background:#fff3bf}.insufficient{background:#ffd6d6}
code{background:#f2f5f8;padding:0 .25em}
"""


def _img(fig: Any, alt: str) -> str:

    data = base64.b64encode(figure_png(fig)).decode("ascii")
    return f'<img alt="{html.escape(alt)}" src="data:image/png;base64,{data}">'


def _num(value: Any, digits: int = 4) -> str:
    if value is None:
        return "–"
    if isinstance(value, (bool, np.bool_)):
        return "yes" if value else "no"
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    if isinstance(value, (float, np.floating)):
        return "–" if not math.isfinite(float(value)) else f"{float(value):.{digits}g}"
    return html.escape(str(value))


def page_start(title: str) -> list[str]:
    r"""The opening of a self-contained report page: doctype, style, ``title`` and heading."""
    return [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        f"<title>{html.escape(title)}</title><style>{_CSS}</style></head><body>",
        f"<h1>{html.escape(title)}</h1>",
    ]


def figure_html(fig: Any, alt: str) -> str:
    r"""A matplotlib figure as an ``<img>`` with an embedded PNG (``alt`` escaped)."""
    return _img(fig, alt)


def cell_html(value: Any, digits: int = 4) -> str:
    r"""A table cell's text: ``digits`` significant digits, "–" for missing, text escaped."""
    return _num(value, digits)


def _matrix_html(matrix: np.ndarray) -> str:
    rows = "".join("<tr>" + "".join(f"<td>{v:.6g}</td>" for v in row) + "</tr>" for row in matrix)
    return f"<table>{rows}</table>"


def _flat_diagnostics(diag: dict, prefix: str = "") -> list[tuple[str, str]]:
    out = []
    for key, value in diag.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            out += _flat_diagnostics(value, name + ".")
        elif isinstance(value, (list, tuple)) and len(value) > 12:
            out.append((name, f"{len(value)} values"))
        elif isinstance(value, (list, tuple)):
            out.append((name, ", ".join(_num(v) for v in value)))
        else:
            out.append((name, _num(value)))
    return out


def _interference_html(calibration: Calibration) -> list[str]:
    """The interference terms, ArduPilot's percentage and the residual reduction."""
    if not calibration.interference:
        return []
    report = calibration.diagnostics.get("compensation", {})
    percent = {t.get("column"): t.get("percent_of_field_at_full") for t in report.get("terms", [])}
    rows = "".join(
        f'<tr><td class="l">{html.escape(k.source)}</td><td class="l">{html.escape(k.column)}</td>'
        f'<td class="l">{", ".join(f"{v:.4g}" for v in k.vector)}</td>'
        f'<td class="l">{html.escape(k.unit)}</td><td>{1e3 * k.delay_s:.1f}</td>'
        f"<td>{_num(percent.get(k.column), 3)}</td></tr>"
        for k in calibration.interference
    )
    reduction = report.get("correlated_residual_reduction")
    return [
        "<h2>Interference <code>m = W (y − o − Σ k x(t − Δt))</code></h2>",
        "<table><tr><th class='l'>source</th><th class='l'>column</th><th class='l'>k</th>"
        "<th class='l'>unit</th><th>delay [ms]</th><th>% of field at full scale</th></tr>"
        + rows
        + "</table>",
        "<p>Current-correlated residual reduced by "
        f"{_num(None if reduction is None else 100 * reduction, 3)} %.</p>",
    ]


def build_report(
    calibration: Calibration,
    data: Recording,
    tests: Sequence[Recording] = (),
    *,
    world: str = "enu",
    forward: str = "x",
    gravity_sign: float = 1.0,
    title: str | None = None,
) -> str:
    r"""HTML text of the report.

    Parameters
    ----------
    calibration : Calibration
    data : Recording
        The recording the calibration was fitted on (raw samples).
    tests : sequence of Recording
        Test recordings with a reference orientation; each gets a row of the comparison
        table (before vs this calibration) and a heading-error figure.
    world, forward, gravity_sign
        As for :func:`magfit.analysis.evaluate.evaluate`.
    title : str, optional
    """

    full = calibration
    if calibration.interference:  # the samples and figures are of the corrected data
        data = remove_interference(calibration.interference, data)
        calibration = calibration.without_interference()
    quality = assess(calibration, data)
    name = title or f"magfit calibration report — {calibration.method or 'calibration'}"
    unit = calibration.unit or "raw units"
    parts = [
        *page_start(name),
        f"<p>Data: <code>{html.escape(data.source or 'in memory')}</code>, "
        f"{len(data)} samples. magfit {__version__}, "
        f"{datetime.now(timezone.utc).strftime('%Y-%m-%d %H:%M UTC')}.</p>",
        "<h2>Verdict</h2>",
        f'<p><span class="verdict {quality.verdict}">{quality.verdict}</span> '
        f"fit {'succeeded' if calibration.success else 'FAILED'}"
        f"{': ' + html.escape(calibration.message) if calibration.message else ''}</p>",
        f"<p>Predicted heading error (random attitudes): "
        f"{_num(quality.predicted_heading_error_deg, 3)}° against the target "
        f"{_num(quality.target_deg, 3)}° (docs/verdict.md).</p>",
    ]
    if quality.reasons:
        parts.append(
            "<ul>" + "".join(f"<li>{html.escape(r)}</li>" for r in quality.reasons) + "</ul>"
        )
    if quality.advice:
        parts.append("<p>Advice:</p><ul>")
        parts += [f"<li>{html.escape(a)}</li>" for a in quality.advice]
        parts.append("</ul>")
    parts += [
        "<h2>Calibration <code>m = W (y − o)</code></h2>",
        "<table>"
        f'<tr><th class="l">method</th><td class="l">{html.escape(calibration.method)}</td></tr>'
        f'<tr><th class="l">frame</th><td class="l">{html.escape(calibration.frame)}</td></tr>'
        f'<tr><th class="l">offset o [{html.escape(unit)}]</th><td class="l">'
        + ", ".join(f"{v:.6g}" for v in calibration.hard_iron_offset)
        + "</td></tr>"
        f'<tr><th class="l">field strength</th><td>{_num(calibration.field_strength)}</td></tr>'
        f'<tr><th class="l">residual rms</th><td>{_num(calibration.residual_rms)}</td></tr>'
        f'<tr><th class="l">samples</th><td>{calibration.n_samples}</td></tr></table>',
        "<p>Soft-iron matrix W:</p>",
        _matrix_html(calibration.soft_iron_matrix),
        *_interference_html(full),
        "<h2>Samples</h2>",
        _img(plot_clouds(data, calibration), "raw and calibrated samples"),
        _img(plot_residuals(data, calibration), "magnitude residual histogram"),
        _img(plot_coverage(data, calibration), "sphere coverage map"),
    ]
    if tests:
        evaluations, rows = [], []
        for rec in tests:
            before = evaluate(None, rec, world=world, forward=forward, gravity_sign=gravity_sign)
            after = evaluate(full, rec, world=world, forward=forward, gravity_sign=gravity_sign)
            evaluations.append(after)
            cells = [
                before.heading_rmse_deg,
                after.heading_rmse_deg,
                quality.predicted_heading_error_deg,
                before.azimuth_rmse_deg,
                after.azimuth_rmse_deg,
            ]
            rows.append(
                f'<tr><td class="l">{html.escape(str(rec.source))}</td><td>{after.n_samples}</td>'
                + "".join(f"<td>{_num(v, 3)}</td>" for v in cells)
                + "</tr>"
            )
        parts += [
            "<h2>Heading accuracy on the test recordings</h2>",
            "<table><tr><th class='l'>test</th><th>samples</th><th>heading RMSE before [°]</th>"
            "<th>heading RMSE after [°]</th><th>predicted [°]</th><th>azimuth RMSE before [°]</th>"
            "<th>azimuth RMSE after [°]</th></tr>" + "".join(rows) + "</table>",
            "<p>Heading: tilt from the accelerometer (the paper's metric). Azimuth: tilt from the "
            "reference orientation. Both after removing the circular-mean offset. Predicted: "
            "the heading RMSE the verdict predicts on random attitudes, next to the measured "
            "one (a test recording covers fewer attitudes).</p>",
            _img(plot_heading_errors(evaluations), "heading error against time"),
        ]
    flat = _flat_diagnostics({"diagnostics": full.diagnostics, "quality": quality.metrics})
    parts.append("<h2>Diagnostics</h2><table>")
    parts += [
        f'<tr><th class="l">{html.escape(k)}</th><td class="l">{v}</td></tr>' for k, v in flat
    ]
    parts.append("</table></body></html>")
    return "\n".join(parts) + "\n"


def write_report(
    calibration: Calibration,
    data: Recording,
    path: str | os.PathLike,
    tests: Sequence[Recording] = (),
    **options: Any,
) -> str:
    """Build the report (see :func:`build_report`) and write it atomically to ``path``."""
    text = build_report(calibration, data, tests, **options)
    atomic_write_text(path, text)
    return os.fspath(path)
