r"""The two bounded sample stores of the live engine.

:class:`BinnedBuffer` (what the live fits and the view use)
    The cells of the one direction grid (:data:`magfit.core.grid.COVERAGE_GRID`, 288
    equal-area cells) each keep the newest :data:`PER_CELL` samples whose direction
    ``(y − c)/|y − c|`` from the binning centre ``c`` falls in them: at most 288 × 6 =
    1728 samples, so a fit costs the same after one minute and after one hour, and an
    orientation held for long fills one cell only (no dwell bias, docs/theory.md §4.7
    rule 4). ``c`` is the mean of the samples before the first fit; after a fit the
    engine re-sorts the kept samples (:meth:`BinnedBuffer.rebin`) about the fit's offset
    when that spreads them over at least as many cells (:meth:`BinnedBuffer.occupied`) as
    their own mean does, else about that mean. The mean lies inside the data, so a wild
    early fit (an offset outside the data, every direction alike) cannot collapse the
    buffer into a few cells and lock it there.
:class:`LiveBuffer` (the binned buffer the engine keeps)
    Two :class:`BinnedBuffer` layers on the same grid and centre: one for the samples
    taken while the device was still, one for the others. The verdict measures the
    rotation to the body frame from still samples only (the dot-product method needs the
    accelerometer to read gravity alone, :func:`magfit.attitude.static.static_mask`), and
    a hand moves through a cell many times after it paused there: in one layer the newest
    moving samples would overwrite the pause (a 40-pause tumble kept 9 still samples of
    774, below the 50 the alignment needs). With two layers a cell keeps its newest 6
    still and its newest 6 moving samples: at most 2 × 1728, and still no dwell bias.
:class:`SampleStore` (what the final fit uses)
    Every accepted sample in arrival order, up to :data:`STORE_CAP`; beyond it the store
    is full and the final fit falls back to the binned buffer (docs/live.md "Which
    samples the calibration uses").
"""

from __future__ import annotations

import numpy as np

from magfit.core.grid import COVERAGE_GRID, EqualAreaGrid
from magfit.live.formats import Samples

__all__ = ["PER_CELL", "STORE_CAP", "BinnedBuffer", "LiveBuffer", "SampleStore"]

#: Samples kept per cell of a binned buffer (288 × 6 = 1728 per layer).
PER_CELL = 6
#: Accepted samples kept for the final fit (100,000: 17 minutes at 100 Hz, 5.6 MB).
STORE_CAP = 100_000

_FIELDS = ("mag", "acc", "gyr", "t")


def _columns(block: Samples) -> dict[str, np.ndarray]:
    return {name: getattr(block, name) for name in _FIELDS if getattr(block, name) is not None}


def _empty(like: dict[str, np.ndarray], n: int) -> dict[str, np.ndarray]:
    return {name: np.zeros((n, *arr.shape[1:])) for name, arr in like.items()}


def _as_samples(columns: dict[str, np.ndarray]) -> Samples:
    return Samples(**{name: columns.get(name) for name in _FIELDS})


class BinnedBuffer:
    r"""The newest ``per_cell`` samples of every cell of ``grid`` (see the module docstring).

    Parameters
    ----------
    per_cell : int
        Samples kept per cell.
    grid : EqualAreaGrid
        The direction grid (default :data:`~magfit.core.grid.COVERAGE_GRID`).
    """

    def __init__(self, per_cell: int = PER_CELL, grid: EqualAreaGrid = COVERAGE_GRID) -> None:
        self.per_cell = int(per_cell)
        self.grid = grid
        self.capacity = grid.n_cells * self.per_cell
        self.clear()

    def clear(self) -> None:
        """Drop every sample."""
        self._cols: dict[str, np.ndarray] | None = None
        self._seq = np.full(self.capacity, -1, dtype=np.int64)
        self._next = np.zeros(self.grid.n_cells, dtype=np.int64)

    def __len__(self) -> int:
        return int(np.count_nonzero(self._seq >= 0))

    def add(
        self,
        block: Samples,
        first_seq: int,
        centre: np.ndarray,
        arrival: np.ndarray | None = None,
    ) -> int:
        r"""Put ``block`` (arrival numbers ``first_seq …``, or ``arrival``, increasing) in the
        cells about ``centre``.

        Returns the number of samples placed (zero-length directions are in no cell).
        """
        cols = _columns(block)
        if self._cols is None:
            self._cols = _empty(cols, self.capacity)
        cells = self.grid.cell_index(block.mag - centre)
        index = np.flatnonzero(cells >= 0)
        cells = cells[index]
        k = self.per_cell
        # the j-th sample of a cell in this block goes to ring position next + j (mod k);
        # only the last k of a cell survive, so earlier ones are not written at all
        order = np.argsort(cells, kind="stable")
        index, cells = index[order], cells[order]
        counts = np.bincount(cells, minlength=self.grid.n_cells)
        starts = np.cumsum(counts) - counts
        rank = np.arange(len(cells)) - starts[cells]
        keep = rank >= counts[cells] - k
        index, cells, rank = index[keep], cells[keep], rank[keep]
        slots = cells * k + (self._next[cells] + rank) % k
        for name, arr in cols.items():
            self._cols[name][slots] = arr[index]
        self._seq[slots] = first_seq + index if arrival is None else arrival[index]
        self._next = (self._next + counts) % k
        return int(counts.sum())

    def contents(self) -> Samples:
        r"""The kept samples in arrival order."""
        return self.columns()[0]

    def columns(self) -> tuple[Samples, np.ndarray]:
        r"""The kept samples in arrival order and their arrival numbers (int64, shape (n,))."""
        if self._cols is None:
            return Samples(np.empty((0, 3))), np.empty(0, dtype=np.int64)
        used = np.flatnonzero(self._seq >= 0)
        order = used[np.argsort(self._seq[used], kind="stable")]
        block = _as_samples({name: arr[order] for name, arr in self._cols.items()})
        return block, self._seq[order]

    def occupied(self, centre: np.ndarray) -> int:
        r"""Cells the kept samples would occupy about ``centre``."""
        if self._cols is None:
            return 0
        used = self._seq >= 0
        cells = self.grid.cell_index(self._cols["mag"][used] - centre)
        return int(np.unique(cells[cells >= 0]).size)

    def rebin(self, centre: np.ndarray) -> None:
        r"""Re-sort the kept samples into the cells about ``centre`` (newest ``per_cell`` each)."""
        if self._cols is None:
            return
        used = np.flatnonzero(self._seq >= 0)
        seq = self._seq[used]
        cells = self.grid.cell_index(self._cols["mag"][used] - centre)
        valid = cells >= 0
        used, seq, cells = used[valid], seq[valid], cells[valid]
        order = np.lexsort((seq, cells))  # by cell, oldest first within a cell
        used, cells = used[order], cells[order]
        counts = np.bincount(cells, minlength=self.grid.n_cells)
        starts = np.cumsum(counts) - counts
        rank = np.arange(len(cells)) - starts[cells]
        drop = np.maximum(counts - self.per_cell, 0)
        keep = rank >= drop[cells]
        slot_in_cell = rank[keep] - drop[cells[keep]]
        slots = cells[keep] * self.per_cell + slot_in_cell
        old = {name: arr[used[keep]] for name, arr in self._cols.items()}
        old_seq = self._seq[used[keep]]
        self._seq[:] = -1
        for name, arr in old.items():
            self._cols[name][slots] = arr
        self._seq[slots] = old_seq
        self._next = np.minimum(counts, self.per_cell) % self.per_cell


class LiveBuffer:
    r"""A :class:`BinnedBuffer` for still samples and one for moving ones (module docstring).

    Parameters
    ----------
    per_cell : int
        Samples kept per cell in each layer.
    grid : EqualAreaGrid
        The direction grid (default :data:`~magfit.core.grid.COVERAGE_GRID`).
    """

    def __init__(self, per_cell: int = PER_CELL, grid: EqualAreaGrid = COVERAGE_GRID) -> None:
        self.still = BinnedBuffer(per_cell, grid)
        self.moving = BinnedBuffer(per_cell, grid)
        self.capacity = self.still.capacity + self.moving.capacity

    def clear(self) -> None:
        """Drop every sample."""
        self.still.clear()
        self.moving.clear()

    def __len__(self) -> int:
        return len(self.still) + len(self.moving)

    def add(
        self, block: Samples, first_seq: int, centre: np.ndarray, still: np.ndarray | None = None
    ) -> int:
        r"""Put ``block`` in the layers; ``still`` (bool, shape (n,)) marks the still samples.

        Returns the number of samples placed.
        """
        if still is None or not still.any():
            return self.moving.add(block, first_seq, centre)
        arrival = first_seq + np.arange(len(block))
        placed = 0
        for layer, mask in ((self.still, still), (self.moving, ~still)):
            if mask.any():
                placed += layer.add(block.select(mask), first_seq, centre, arrival[mask])
        return placed

    def contents(self) -> Samples:
        r"""The kept samples of both layers in arrival order."""
        a, sa = self.still.columns()
        b, sb = self.moving.columns()
        if not len(a) or not len(b):
            return b if not len(a) else a
        order = np.argsort(np.concatenate([sa, sb]), kind="stable")
        cols = {}
        for name in _FIELDS:
            x, y = getattr(a, name), getattr(b, name)
            if x is not None and y is not None:
                cols[name] = np.concatenate([x, y])[order]
        return _as_samples(cols)

    def occupied(self, centre: np.ndarray) -> int:
        r"""Cells the kept samples of both layers would occupy about ``centre``."""
        mag = self.contents().mag
        cells = self.still.grid.cell_index(mag - centre) if len(mag) else np.empty(0, int)
        return int(np.unique(cells[cells >= 0]).size)

    def rebin(self, centre: np.ndarray) -> None:
        r"""Re-sort both layers about ``centre``."""
        self.still.rebin(centre)
        self.moving.rebin(centre)


class SampleStore:
    r"""Every accepted sample in arrival order, up to ``cap`` (then :attr:`full`)."""

    def __init__(self, cap: int = STORE_CAP) -> None:
        self.cap = int(cap)
        self.clear()

    def clear(self) -> None:
        """Drop every sample."""
        self._cols: dict[str, np.ndarray] | None = None
        self.n = 0
        self.full = False

    def add(self, block: Samples) -> None:
        r"""Append ``block``; once more than ``cap`` samples came, the store is :attr:`full`."""
        if self.full:
            return
        cols = _columns(block)
        if self.n + len(block) > self.cap:
            self.full = True
            self._cols = None
            return
        if self._cols is None:
            self._cols = _empty(cols, min(max(1024, 2 * len(block)), self.cap))
        size = len(self._cols["mag"])
        if self.n + len(block) > size:
            grown = _empty(cols, min(max(2 * size, self.n + len(block)), self.cap))
            for name, arr in self._cols.items():
                grown[name][: self.n] = arr[: self.n]
            self._cols = grown
        for name, arr in cols.items():
            self._cols[name][self.n : self.n + len(block)] = arr
        self.n += len(block)

    def contents(self) -> Samples:
        r"""The samples stored (a copy), or an empty block when none or :attr:`full`."""
        if self._cols is None:
            return Samples(np.empty((0, 3)))
        return _as_samples({name: arr[: self.n].copy() for name, arr in self._cols.items()})
