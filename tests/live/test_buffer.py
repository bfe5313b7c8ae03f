"""The binned buffer against an independent dict-of-lists copy of its rule; the store."""

from __future__ import annotations

import numpy as np

from helpers import unit_vectors
from magfit.core.grid import COVERAGE_GRID
from magfit.live.buffer import BinnedBuffer, LiveBuffer, SampleStore
from magfit.live.formats import Samples


def _oracle(mag: np.ndarray, centre: np.ndarray, k: int) -> list[int]:
    """Arrival numbers kept: the newest ``k`` of every cell, by a plain loop."""
    kept: dict[int, list[int]] = {}
    for i, cell in enumerate(COVERAGE_GRID.cell_index(mag - centre)):
        if cell >= 0:
            kept.setdefault(int(cell), []).append(i)
            kept[int(cell)] = kept[int(cell)][-k:]
    return sorted(i for seqs in kept.values() for i in seqs)


def _stream(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    # a slow random walk of directions with long holds: cells fill unevenly
    u = unit_vectors(n // 10, rng).repeat(10, axis=0)
    return 40.0 * u + rng.normal(scale=0.5, size=(len(u), 3)) + [5.0, -3.0, 2.0]


def _arrival(buffer_mag: np.ndarray, mag: np.ndarray) -> list[int]:
    index = {tuple(row): i for i, row in enumerate(mag)}
    return [index[tuple(row)] for row in buffer_mag]


def test_newest_per_cell_in_blocks_equals_the_plain_rule():
    mag = _stream(5000, seed=1)
    centre = np.array([5.0, -3.0, 2.0])
    buf = BinnedBuffer(per_cell=4)
    for start in range(0, len(mag), 137):
        buf.add(Samples(mag[start : start + 137]), start, centre)
    got = _arrival(buf.contents().mag, mag)
    assert got == _oracle(mag, centre, 4)  # in arrival order, the same samples
    assert len(buf) <= 4 * COVERAGE_GRID.n_cells


def test_rebin_keeps_the_newest_per_cell_about_the_new_centre():
    mag = _stream(4000, seed=2)
    buf = BinnedBuffer(per_cell=5)
    buf.add(Samples(mag), 0, mag.mean(axis=0) + np.array([30.0, 0.0, 0.0]))  # a poor first centre
    kept = _arrival(buf.contents().mag, mag)
    centre = np.array([5.0, -3.0, 2.0])
    buf.rebin(centre)
    got = _arrival(buf.contents().mag, mag)
    assert got == [kept[i] for i in _oracle(mag[kept], centre, 5)]
    # adding after a rebin continues the rings where they are
    more = _stream(600, seed=3)
    buf.add(Samples(more), len(mag), centre)
    every = np.vstack([mag[got], more])
    assert _arrival(buf.contents().mag, every) == _oracle(every, centre, 5)


def test_buffer_carries_acc_gyr_t_with_the_field():
    rng = np.random.default_rng(0)
    mag = unit_vectors(300, rng)
    block = Samples(mag, acc=mag * 2, gyr=mag * 3, t=np.arange(300.0))
    buf = BinnedBuffer(per_cell=1)
    buf.add(block, 0, np.zeros(3))
    out = buf.contents()
    np.testing.assert_array_equal(out.acc, out.mag * 2)
    np.testing.assert_array_equal(out.gyr, out.mag * 3)
    np.testing.assert_array_equal(out.t, [np.flatnonzero((mag == m).all(1))[0] for m in out.mag])
    buf.clear()
    assert len(buf) == 0 and len(buf.contents()) == 0


def test_store_keeps_everything_until_the_cap():
    store = SampleStore(cap=2500)
    rng = np.random.default_rng(0)
    blocks = [rng.normal(size=(n, 3)) for n in (1, 700, 1023, 600)]
    for b in blocks:
        store.add(Samples(b, t=b[:, 0]))
    np.testing.assert_array_equal(store.contents().mag, np.vstack(blocks))
    np.testing.assert_array_equal(store.contents().t, np.vstack(blocks)[:, 0])
    assert not store.full
    store.add(Samples(rng.normal(size=(200, 3)), t=np.zeros(200)))
    assert store.full and len(store.contents()) == 0
    store.clear()
    assert not store.full and store.n == 0


def test_live_buffer_keeps_still_and_moving_samples_per_cell_apart():
    mag = _stream(3000, seed=8)
    centre = np.array([5.0, -3.0, 2.0])
    still = np.zeros(len(mag), dtype=bool)
    still[100:400] = True  # a pause early on; the board then moves through every cell
    acc = np.c_[np.zeros((len(mag), 2)), np.arange(len(mag), dtype=float)]  # acc z = arrival
    buf = LiveBuffer(per_cell=4)
    for start in range(0, len(mag), 250):
        stop = start + 250
        buf.add(Samples(mag[start:stop], acc=acc[start:stop]), start, centre, still[start:stop])
    kept = buf.contents()
    seq = kept.acc[:, 2].astype(int)
    # each layer is the newest 4 per cell of its own samples (the oracle on each subset)
    idx_still, idx_moving = np.flatnonzero(still), np.flatnonzero(~still)
    expected = sorted(
        [int(idx_still[i]) for i in _oracle(mag[still], centre, 4)]
        + [int(idx_moving[i]) for i in _oracle(mag[~still], centre, 4)]
    )
    assert seq.tolist() == expected  # in arrival order
    assert np.count_nonzero(still[seq]) == len(_oracle(mag[still], centre, 4)) > 0
    np.testing.assert_array_equal(kept.mag, mag[seq])
    assert len(buf) == len(seq) <= buf.capacity
    buf.rebin(centre + 1.0)
    assert len(buf) <= len(seq) and buf.occupied(centre) > 0
    buf.clear()
    assert len(buf) == 0 and len(buf.contents()) == 0
