r"""The fleet report: one self-contained HTML page of a fleet table's statistics.

``magfit batch … --report fleet.html`` calls :func:`write_fleet_report`. The page uses
the calibration report's style and helpers (:mod:`magfit.outputs.report`): figures are
embedded PNGs, every text from the data (paths, device ids, errors) is escaped. It shows
the verdicts, the distribution of every metric of :mod:`magfit.batch.stats` with the
fleet median and the robust 3σ band, the flagged units with their reasons, the results
over time of the devices with several logs, and the files that failed.
"""

from __future__ import annotations

import html
import os
from datetime import datetime, timezone

import numpy as np
import pandas as pd

from magfit.batch.stats import K_SIGMA, METRICS, FleetStats, fleet_stats
from magfit.core.files import atomic_write_text, message_text
from magfit.core.version import __version__
from magfit.outputs.plot import new_figure
from magfit.outputs.report import cell_html, figure_html, page_start

__all__ = ["build_fleet_report", "write_fleet_report"]

#: Rows shown in each table of the report (the table file has them all).
MAX_TABLE_ROWS = 200
#: Devices drawn in the over-time figure.
MAX_SERIES = 12


def _text(value: object) -> str:
    if value is None or (not isinstance(value, str) and pd.isna(value)):
        return "–"
    return html.escape(message_text(value, 200))


def _table(header: list[str], rows: list[list[str]], total: int) -> str:
    head = "".join(f'<th class="l">{html.escape(h)}</th>' for h in header)
    body = "".join(
        "<tr>" + "".join(f'<td class="l">{c}</td>' for c in row) + "</tr>" for row in rows
    )
    more = (
        f"<p>… and {total - len(rows)} more rows (all are in the table).</p>"
        if total > len(rows)
        else ""
    )
    return f"<table><tr>{head}</tr>{body}</table>{more}"


def _histograms(stats: FleetStats, unit: str):
    chosen = [m for m in stats.metrics if m.unit == unit and m.n_units]
    if not chosen:
        return None
    cols = 4
    rows = -(-len(chosen) // cols)
    fig = new_figure(13, 2.8 * rows)
    for k, m in enumerate(chosen):
        ax = fig.add_subplot(rows, cols, k + 1)
        ax.hist(m.values, bins=min(60, max(10, len(m.values) // 5)), color="#1f77b4")
        ax.axvline(m.center, color="#1d2630", lw=1)
        if np.isfinite(m.sigma):
            for edge in m.bounds:
                ax.axvline(edge, color="#d62728", lw=1, ls="--")
        ax.set_title(f"{METRICS[m.metric]} [{unit}]" if "offset" in m.metric else METRICS[m.metric])
        ax.tick_params(labelsize=8)
    return fig


def _over_time(series: pd.DataFrame):
    series = series[np.isfinite(series["file_time"].astype(float))]
    devices = list(dict.fromkeys(series["device_id"].astype(str)))[:MAX_SERIES]
    if not devices:
        return None
    fig = new_figure(13, 3.6)
    for j, axis in enumerate("xyz"):
        ax = fig.add_subplot(1, 3, j + 1)
        for dev in devices:
            one = series[series["device_id"].astype(str) == dev]
            when = pd.to_datetime(one["file_time"].astype(float), unit="s")  # UTC, naive
            ax.plot(when, one[f"offset_{axis}"], marker="o", ms=3, lw=1, label=dev)
        ax.set_title(f"offset {axis} over time")
        ax.tick_params(labelsize=7, labelrotation=30)
    fig.axes[0].legend(fontsize=7)
    return fig


def build_fleet_report(table: pd.DataFrame, *, title: str = "magfit fleet report") -> str:
    r"""HTML text of the fleet report of ``table`` (a fleet table).

    Parameters
    ----------
    table : pandas.DataFrame
        As :func:`magfit.batch.table.read_table` returns.
    title : str
    """
    stats = fleet_stats(table)
    parts = [
        *page_start(title),
        f"<p>{stats.n_files} files, {stats.n_rows} rows. magfit {__version__}, "
        f"{datetime.now(timezone.utc).strftime('%Y-%m-%d %H:%M UTC')}.</p>",
        "<h2>Verdicts</h2>",
        _table(
            ["verdict", "rows"],
            [[html.escape(k), str(v)] for k, v in stats.verdicts.items()],
            len(stats.verdicts),
        ),
        "<h2>Distributions</h2>",
        f"<p>Fleet median (solid) and median ± {K_SIGMA:g}σ with σ = 1.4826·MAD over the "
        "units (dashed); each device counts once. Successful fits only, per unit label.</p>",
    ]
    rows = []
    for m in stats.metrics:
        lo, hi = m.bounds
        rows.append(
            [
                html.escape(METRICS[m.metric]),
                html.escape(m.unit),
                str(m.n_units),
                cell_html(m.center),
                cell_html(m.sigma),
                cell_html(lo),
                cell_html(hi),
            ]
        )
    parts.append(
        _table(
            ["metric", "unit", "units", "median", "σ (MAD)", "low bound", "high bound"],
            rows,
            len(rows),
        )
    )
    for unit in dict.fromkeys(m.unit for m in stats.metrics):
        fig = _histograms(stats, unit)
        if fig is not None:
            parts.append(figure_html(fig, f"distributions of the fleet ({unit})"))
    parts.append(f"<h2>Flagged units ({len(stats.flagged)})</h2>")
    flagged = stats.flagged.head(MAX_TABLE_ROWS)
    parts.append(
        _table(
            ["path", "device", "instance", "reasons"],
            [
                [_text(r.path), _text(r.device_id), _text(r.instance), _text(r.reasons)]
                for r in flagged.itertuples()
            ],
            len(stats.flagged),
        )
        if len(stats.flagged)
        else "<p>No unit is beyond the robust 3σ band.</p>"
    )
    parts.append("<h2>Devices over time</h2>")
    if len(stats.series):
        fig = _over_time(stats.series)
        if fig is not None:
            parts.append(figure_html(fig, "offsets of devices over time"))
        shown = stats.series.head(MAX_TABLE_ROWS)
        parts.append(
            _table(
                [
                    "device",
                    "instance",
                    "file time (UTC)",
                    "path",
                    "offset x",
                    "offset y",
                    "offset z",
                    "raw field",
                ],
                [
                    [
                        _text(r.device_id),
                        _text(r.instance),
                        _text(
                            datetime.fromtimestamp(r.file_time, timezone.utc).isoformat(
                                timespec="seconds"
                            )
                            if np.isfinite(r.file_time)
                            else None
                        ),
                        _text(r.path),
                        cell_html(r.offset_x),
                        cell_html(r.offset_y),
                        cell_html(r.offset_z),
                        cell_html(r.raw_field),
                    ]
                    for r in shown.itertuples()
                ],
                len(stats.series),
            )
        )
    else:
        parts.append("<p>No device appears in more than one log.</p>")
    parts.append(f"<h2>Files that failed ({len(stats.errors)})</h2>")
    if len(stats.errors):
        parts.append(
            _table(
                ["path", "error"],
                [
                    [_text(r.path), _text(r.error)]
                    for r in stats.errors.head(MAX_TABLE_ROWS).itertuples()
                ],
                len(stats.errors),
            )
        )
    parts.append("</body></html>")
    return "\n".join(parts) + "\n"


def write_fleet_report(table: pd.DataFrame, path: str | os.PathLike) -> str:
    r"""Build the fleet report of ``table`` and write it atomically to ``path``."""
    atomic_write_text(path, build_fleet_report(table))
    return os.fspath(path)
