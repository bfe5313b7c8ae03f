r"""Fleet statistics: distributions, units beyond a robust 3σ, a device's results over time.

Only rows of successful fits enter the statistics, grouped by unit label (a fleet mixing
µT and mG logs is compared within each label). For each metric of :data:`METRICS`

* every unit counts once: a unit is a ``device_id`` (with its instance) when known, else
  a file, and its value is the median over its logs, so a device with a hundred logs
  does not set the fleet's centre;
* the centre is the median of the units' values and the spread
  ``σ = 1.4826 · MAD`` (median absolute deviation), a consistent estimate of the
  standard deviation for normal data that a few outliers cannot inflate;
* a row whose value is more than :data:`K_SIGMA` = 3 such σ from the centre is flagged
  with the metric, its value, the centre and the distance in σ. For normal data a
  3σ two-sided test flags 0.27 % of the units per metric by chance.

A group with fewer than :data:`MIN_UNITS` units, or a metric whose MAD is zero, flags
nothing: the spread is not estimated.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pandas as pd

__all__ = [
    "COLUMNS_USED",
    "K_SIGMA",
    "METRICS",
    "MIN_UNITS",
    "FleetStats",
    "MetricStats",
    "fleet_stats",
]

#: Metric column → what it is (the columns are those of the fleet table).
METRICS: dict[str, str] = {
    "offset_x": "hard-iron offset x",
    "offset_y": "hard-iron offset y",
    "offset_z": "hard-iron offset z",
    "scale_x": "relative scale x",
    "scale_y": "relative scale y",
    "scale_z": "relative scale z",
    "raw_field": "raw field magnitude",
}
#: Metrics in the data's unit (the others are ratios).
_IN_UNIT = frozenset({"offset_x", "offset_y", "offset_z", "raw_field"})
#: The table columns :func:`fleet_stats` reads (read only these from a large table).
COLUMNS_USED = (
    "path",
    "device_id",
    "instance",
    "unit",
    "success",
    "verdict",
    "error",
    "file_time",
    *METRICS,
)
#: Robust distances (σ) beyond which a unit is flagged.
K_SIGMA = 3.0
#: Fewest units for which a spread is estimated.
MIN_UNITS = 5
#: 1 / Φ⁻¹(3/4): MAD → σ for normal data.
MAD_TO_SIGMA = 1.4826


@dataclass
class MetricStats:
    r"""One metric of one unit group.

    Attributes
    ----------
    metric, unit : str
        Column and unit label.
    n_units : int
        Units with a value.
    center, sigma : float
        Median of the units' values and ``1.4826 · MAD`` (NaN when not estimated).
    values : ndarray
        Every row's value (for the histogram).
    """

    metric: str
    unit: str
    n_units: int
    center: float
    sigma: float
    values: np.ndarray

    @property
    def bounds(self) -> tuple[float, float]:
        r"""``center ± K_SIGMA · sigma``."""
        return self.center - K_SIGMA * self.sigma, self.center + K_SIGMA * self.sigma


@dataclass
class FleetStats:
    r"""What :func:`fleet_stats` found.

    Attributes
    ----------
    n_rows, n_files : int
    verdicts : dict of str to int
        Rows per verdict (a failed fit's verdict included); ``"error"`` counts the rows of
        files that could not be processed. The counts add up to ``n_rows``.
    n_failed : int
        Rows whose fit ran but failed (their verdict is ``"insufficient"``).
    metrics : list of MetricStats
    flagged : pandas.DataFrame
        ``path, device_id, instance, unit, distance_sigma, reasons``: one row per flagged
        table row, the farthest (largest robust distance, in σ) first.
    errors : pandas.DataFrame
        ``path, error``: files that could not be processed.
    series : pandas.DataFrame
        Devices with several logs: ``device_id, instance, file_time, path`` and the
        metrics, sorted by device and time.
    """

    n_rows: int
    n_files: int
    verdicts: dict
    n_failed: int = 0
    metrics: list = field(default_factory=list)
    flagged: pd.DataFrame = field(default_factory=pd.DataFrame)
    errors: pd.DataFrame = field(default_factory=pd.DataFrame)
    series: pd.DataFrame = field(default_factory=pd.DataFrame)


def _unit_key(table: pd.DataFrame) -> pd.Series:
    device = table["device_id"].astype("string")
    instance = table["instance"].astype("string").fillna("")
    return device.where(device.isna(), device + "#" + instance).fillna(table["path"])


def _fmt(value: float) -> str:
    return f"{value:.4g}"


def fleet_stats(table: pd.DataFrame) -> FleetStats:
    r"""Distributions and flagged units of a fleet table (see the module docstring).

    Parameters
    ----------
    table : pandas.DataFrame
        A fleet table (:func:`magfit.batch.table.read_table`); the metric columns,
        ``path``, ``device_id``, ``instance``, ``unit``, ``success``, ``verdict``,
        ``error`` and ``file_time`` are used.

    Returns
    -------
    FleetStats
    """
    error = table["error"].notna()
    ok = table["success"].fillna(False).astype(bool) & ~error
    verdicts = table.loc[~error, "verdict"].fillna("(none)").value_counts()
    counts = {str(k): int(v) for k, v in verdicts.items()}
    if error.any():
        counts["error"] = int(error.sum())
    good = table[ok].copy()
    good["_unit"] = _unit_key(good)
    good["_label"] = good["unit"].astype("string").fillna("(no unit)")
    reasons: dict[int, list[str]] = {}
    farthest: dict[int, float] = {}
    metrics: list[MetricStats] = []
    for label, group in good.groupby("_label", sort=True):
        for metric, what in METRICS.items():
            values = group[metric].astype(float)
            have = values.notna() & np.isfinite(values)
            per_unit = values[have].groupby(group.loc[have, "_unit"]).median()
            n = len(per_unit)
            center = float(per_unit.median()) if n else np.nan
            sigma = np.nan
            if n >= MIN_UNITS:
                mad = float((per_unit - center).abs().median())
                sigma = MAD_TO_SIGMA * mad if mad > 0 else np.nan
            metrics.append(
                MetricStats(metric, str(label), n, center, sigma, values[have].to_numpy())
            )
            if not np.isfinite(sigma):
                continue
            z = (values[have] - center) / sigma
            for idx, dist in z[z.abs() > K_SIGMA].items():
                shown = f"{_fmt(values[idx])} {label}" if metric in _IN_UNIT else _fmt(values[idx])
                farthest[idx] = max(farthest.get(idx, 0.0), abs(float(dist)))
                reasons.setdefault(idx, []).append(
                    f"{what} {shown} is {abs(dist):.1f}σ "
                    f"{'above' if dist > 0 else 'below'} the fleet median {_fmt(center)} "
                    f"(σ {_fmt(sigma)})"
                )
    index = sorted(reasons, key=lambda i: (-farthest[i], i))  # farthest first
    flagged = table.loc[index, ["path", "device_id", "instance", "unit"]].copy()
    flagged["distance_sigma"] = [farthest[i] for i in index]
    flagged["reasons"] = ["; ".join(reasons[i]) for i in index]
    devices = good[good["device_id"].notna()]
    several = devices.groupby("_unit")["path"].transform("size") > 1
    series = devices.loc[several, ["device_id", "instance", "file_time", "path", *METRICS]]
    series = series.sort_values(["device_id", "instance", "file_time"], kind="stable")
    return FleetStats(
        n_rows=len(table),
        n_files=int(table["path"].nunique()),
        verdicts=counts,
        n_failed=int((~ok & ~error).sum()),
        metrics=metrics,
        flagged=flagged.reset_index(drop=True),
        errors=table.loc[error, ["path", "error"]].reset_index(drop=True),
        series=series.reset_index(drop=True),
    )
