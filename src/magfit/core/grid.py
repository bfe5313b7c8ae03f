r"""The equal-area direction grid: bands of equal height in z × equal longitude sectors.

Every direction count in magfit uses this one grid (docs/theory.md §2.4 item 2): the
coverage fraction of :func:`magfit.analysis.diagnostics.coverage_fraction` and of the
report's coverage map, MotionCal's "gaps" (a coarser resolution of the same grid) and the
direction gating of the recursive least squares fit (docs/theory.md §4.7 rule 4).

Construction
    A unit vector ``u = (x, y, z)`` falls in band ``i = ⌊(z + 1)/2 · n_bands⌋`` and sector
    ``j = ⌊(atan2(y, x) + π)/(2π) · n_sectors⌋`` (both clipped to the last index, so that
    ``z = 1`` and ``atan2 = π`` belong to the last band and sector); its cell is
    ``i·n_sectors + j``. By Archimedes' hat-box theorem the zone ``z₀ ≤ z < z₁`` of the
    unit sphere has area ``2π(z₁ − z₀)``, so every band has area ``4π/n_bands`` and every
    cell ``4π/(n_bands·n_sectors)`` sr: the cells are exactly equal in area (not in shape:
    the polar cells are wedges). Band ``i`` spans latitudes ``asin(z₀)`` to ``asin(z₁)``.
Resolutions
    :data:`COVERAGE_GRID` (12 × 24 = 288 cells, NXP's buffer layout) for the coverage
    fraction and the gating; :data:`REGION_GRID` (5 × 20 = 100 cells, MotionCal's count of
    regions, sectors of 18° and bands of 23° latitude at the equator, i.e. about square
    there) for the gaps metric.
Cell centres
    The point at the middle height and middle longitude of a cell,
    ``z_c = −1 + (2i + 1)/n_bands``, ``φ_c = −π + (2j + 1)π/n_sectors``: it halves the
    cell's area both ways, and :meth:`EqualAreaGrid.cell_index` maps it back to its cell.
Invalid directions
    Zero-length and non-finite vectors are in no cell (index −1): they are not counted.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from magfit.core.errors import InputError

__all__ = ["COVERAGE_GRID", "REGION_GRID", "EqualAreaGrid"]


def _as_vectors(directions: object) -> np.ndarray:
    try:
        arr = np.asarray(directions, dtype=float)
    except (TypeError, ValueError):
        raise InputError("Expected `directions` to be numeric with shape (N, 3).") from None
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise InputError(f"Expected `directions` to have shape (N, 3), got {arr.shape}.")
    return arr


@dataclass(frozen=True)
class EqualAreaGrid:
    r"""``n_bands`` bands of equal height in z × ``n_sectors`` longitude sectors.

    Parameters
    ----------
    n_bands : int
        Bands of height ``2/n_bands`` in the z component (≥ 1).
    n_sectors : int
        Sectors of ``360°/n_sectors`` in longitude ``atan2(y, x)`` (≥ 1).

    Raises
    ------
    InputError
        A size that is not a positive integer.

    Examples
    --------
    >>> grid = EqualAreaGrid(12, 24)
    >>> grid.n_cells
    288
    >>> grid.cell_index([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 0.0, 0.0]]).tolist()
    [276, 156, -1]
    >>> grid.coverage([[0.0, 0.0, 1.0], [0.0, 0.0, 2.0]]) == 1 / 288
    True
    """

    n_bands: int = 12
    n_sectors: int = 24

    def __post_init__(self) -> None:
        for name in ("n_bands", "n_sectors"):
            value = getattr(self, name)
            ok = isinstance(value, (int, np.integer)) and not isinstance(value, bool)
            if not ok or value < 1:
                raise InputError(
                    f"grid must be at least 1 × 1, got {self.n_bands!r} × {self.n_sectors!r}"
                )
            object.__setattr__(self, name, int(value))

    @property
    def n_cells(self) -> int:
        """Number of cells, ``n_bands · n_sectors``."""
        return self.n_bands * self.n_sectors

    @property
    def cell_area(self) -> float:
        """Solid angle of every cell, ``4π/n_cells`` sr."""
        return 4.0 * math.pi / self.n_cells

    @property
    def z_edges(self) -> np.ndarray:
        """Band edges in z, shape (n_bands + 1,), from −1 to 1."""
        return np.linspace(-1.0, 1.0, self.n_bands + 1)

    @property
    def longitude_edges(self) -> np.ndarray:
        """Sector edges in longitude ``atan2(y, x)``, radians, shape (n_sectors + 1,), −π to π."""
        return np.linspace(-math.pi, math.pi, self.n_sectors + 1)

    def cell_index(self, directions: object) -> np.ndarray:
        r"""Cell of each direction.

        Parameters
        ----------
        directions : array_like, shape (N, 3)
            Directions of any length (normalised here; only their direction matters).

        Returns
        -------
        ndarray of int64, shape (N,)
            ``band·n_sectors + sector`` in ``[0, n_cells)``; −1 for zero-length or
            non-finite vectors.
        """
        d = _as_vectors(directions)
        # scale each row by its largest component first: no overflow or underflow in |d|
        big = np.max(np.abs(d), axis=1) if len(d) else np.zeros(0)
        valid = np.isfinite(big) & (big > 0.0) & np.all(np.isfinite(d), axis=1)
        d = np.where(valid[:, None], d, 1.0) / np.where(valid, big, 1.0)[:, None]
        z = np.clip(d[:, 2] / np.sqrt(np.einsum("ij,ij->i", d, d)), -1.0, 1.0)
        lon = np.arctan2(d[:, 1], d[:, 0])
        band = np.minimum(((z + 1.0) * 0.5 * self.n_bands).astype(np.int64), self.n_bands - 1)
        sector = ((lon + math.pi) / (2.0 * math.pi) * self.n_sectors).astype(np.int64)
        sector = np.clip(sector, 0, self.n_sectors - 1)
        return np.where(valid, band * self.n_sectors + sector, -1)

    def counts(self, directions: object) -> np.ndarray:
        r"""Directions per cell.

        Parameters
        ----------
        directions : array_like, shape (N, 3)

        Returns
        -------
        ndarray of int64, shape (n_cells,)
            Row-major in (band, sector): ``counts.reshape(n_bands, n_sectors)[i, j]`` is
            band ``i`` (from the −z pole) and sector ``j`` (from longitude −π). Invalid
            directions are not counted.
        """
        cells = self.cell_index(directions)
        return np.bincount(cells[cells >= 0], minlength=self.n_cells).astype(np.int64)

    def coverage(self, directions: object) -> float:
        r"""Occupied fraction of the cells, in [0, 1].

        Parameters
        ----------
        directions : array_like, shape (N, 3)

        Returns
        -------
        float
            ``(number of cells with at least one direction) / n_cells``.
        """
        return float(np.count_nonzero(self.counts(directions)) / self.n_cells)

    def centres(self) -> np.ndarray:
        r"""Unit vectors at the middle height and longitude of every cell.

        Returns
        -------
        ndarray, shape (n_cells, 3)
            Row ``i·n_sectors + j`` is the centre of band ``i``, sector ``j``.
        """
        z = -1.0 + (2.0 * np.arange(self.n_bands) + 1.0) / self.n_bands
        lon = -math.pi + (2.0 * np.arange(self.n_sectors) + 1.0) * math.pi / self.n_sectors
        zz, ll = np.meshgrid(z, lon, indexing="ij")
        r = np.sqrt(1.0 - zz * zz)
        return np.column_stack([(r * np.cos(ll)).ravel(), (r * np.sin(ll)).ravel(), zz.ravel()])


#: The coverage and gating grid (NXP's 12 × 24 buffer layout, docs/theory.md §2.4 item 2).
COVERAGE_GRID = EqualAreaGrid(12, 24)
#: MotionCal's 100 regions as the same construction at 5 × 20 (docs/theory.md §2.4 item 5).
REGION_GRID = EqualAreaGrid(5, 20)
