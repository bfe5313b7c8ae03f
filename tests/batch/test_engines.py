"""The engines: the same table from the serial path, the pool and a LocalCluster; a worker
killed mid-run; a bounded submission window."""

from __future__ import annotations

import os
import signal

import pandas as pd
import pytest

import magfit
import magfit.batch
from magfit.batch.engines import Dask, Pool, Serial, make_engine
from magfit.batch.tasks import Options

pytest.importorskip("distributed")
psutil = pytest.importorskip("psutil")  # installed with distributed


def _same(table: pd.DataFrame, reference: pd.DataFrame) -> None:
    keep = [c for c in reference.columns if c != "wall_s"]
    a = table.sort_values(["path", "instance"]).reset_index(drop=True)[keep]
    b = reference.sort_values(["path", "instance"]).reset_index(drop=True)[keep]
    pd.testing.assert_frame_equal(a, b, check_exact=False, rtol=1e-9)


def _kill_a_worker_after(n: int):
    r"""An ``on_rows`` callback that SIGKILLs one worker process after ``n`` files.

    Workers are the processes below this one other than multiprocessing's helpers (the
    resource tracker and the forkserver, children of this process): pool workers are
    children of the forkserver, LocalCluster workers children of this process (their
    nannies run in it).
    """
    seen = {"files": 0, "killed": None}
    me = os.getpid()
    helpers = ("resource_tracker", "forkserver")

    def on_rows(rows):
        seen["files"] += 1
        if seen["files"] == n and seen["killed"] is None:
            below = psutil.Process(me).children(recursive=True)
            workers = [
                p
                for p in below
                if p.ppid() != me or not any(h in " ".join(p.cmdline()) for h in helpers)
            ]
            assert workers, "no worker process found"
            os.kill(workers[0].pid, signal.SIGKILL)
            seen["killed"] = workers[0].pid

    return on_rows, seen


def test_the_serial_table_has_every_file_once(serial_table, fleet):
    _, manifest = fleet
    assert sorted(serial_table["path"]) == sorted(manifest["kinds"])
    assert serial_table["sha256"].notna().sum() == 200


def test_the_pool_gives_the_serial_table(serial_table, fleet_inputs, fleet_options):
    _same(magfit.batch.run(fleet_inputs, workers=2, **fleet_options), serial_table)


def test_a_two_worker_local_cluster_gives_the_serial_table(
    serial_table, fleet_inputs, fleet_options
):
    _same(magfit.batch.run(fleet_inputs, scheduler="local:2", **fleet_options), serial_table)


def test_a_pool_worker_killed_mid_run_and_the_batch_completes(
    serial_table, fleet_inputs, fleet_options
):
    on_rows, seen = _kill_a_worker_after(20)
    table = magfit.batch.run(fleet_inputs, workers=2, on_rows=on_rows, **fleet_options)
    assert seen["killed"] is not None
    _same(table, serial_table)  # every file, none lost, none marked as a crash


def test_a_dask_worker_killed_mid_run_and_the_batch_completes(
    serial_table, fleet_inputs, fleet_options
):
    on_rows, seen = _kill_a_worker_after(20)
    table = magfit.batch.run(fleet_inputs, scheduler="local:2", on_rows=on_rows, **fleet_options)
    assert seen["killed"] is not None
    _same(table, serial_table)


def test_a_file_that_kills_its_worker_every_time_becomes_an_error_row(tmp_path, monkeypatch):
    import magfit.batch.engines as engines

    monkeypatch.setattr(engines, "_work", _deadly_work)
    names = [str(tmp_path / f"f{i}.csv") for i in range(4)] + ["KILL"]
    rows = [r for rows in Pool(2, retries=1).results(names, Options()) for r in rows]
    by_path = {r["path"]: r for r in rows}
    assert set(by_path) == set(names)
    assert "died 2 times" in by_path["KILL"]["error"]
    assert all("No such file" in by_path[n]["error"] for n in names[:4])


def _deadly_work(path: str) -> list:
    from magfit.batch.engines import _STATE
    from magfit.batch.tasks import process

    if path == "KILL":
        os.kill(os.getpid(), signal.SIGKILL)
    return process(path, _STATE["opts"], _STATE["done"])


@pytest.mark.parametrize("engine", [Serial(), Pool(2, window=3)])
def test_paths_are_consumed_at_most_a_window_ahead(engine, tmp_path):
    taken = []

    def paths():
        for i in range(40):
            taken.append(i)
            yield str(tmp_path / f"{i}.csv")

    results = engine.results(paths(), Options())
    next(results)
    assert len(taken) <= engine.window + 1
    assert sum(1 for _ in results) == 39


def test_make_engine_choices():
    assert isinstance(make_engine(1), Serial)
    assert isinstance(make_engine(3), Pool) and make_engine(3).window == 12
    assert isinstance(make_engine(scheduler="local:2"), Dask)
    with pytest.raises(magfit.InputError, match="exclude"):
        make_engine(2, "local:2")
    with pytest.raises(magfit.InputError, match="N >= 1"):
        make_engine(scheduler="local:zero")
    with pytest.raises(magfit.InputError, match=">= 1"):
        make_engine(0)


def test_an_existing_cluster_by_its_address(serial_table, fleet, fleet_options):
    import logging

    from distributed import LocalCluster

    folder, _ = fleet
    with LocalCluster(
        n_workers=1,
        threads_per_worker=2,
        processes=False,
        protocol="tcp",
        host="127.0.0.1",
        dashboard_address=None,
        silence_logs=logging.ERROR,
    ) as cluster:
        table = magfit.batch.run(
            [str(folder / "dev00*" / "*.csv")], scheduler=cluster.scheduler_address, **fleet_options
        )
    reference = serial_table[serial_table["path"].isin(table["path"])]
    assert len(table) == len(reference) == 30
    _same(table, reference)


def test_an_unreachable_scheduler_is_a_usage_error():
    engine = Dask("tcp://127.0.0.1:9", connect_timeout=2.0)
    with pytest.raises(magfit.InputError, match="reach"):
        next(engine.results(iter(["a.csv"]), Options()))


def _always_dies(path: str) -> list:
    os.kill(os.getpid(), signal.SIGKILL)


def test_workers_that_die_on_every_file_stop_the_run(tmp_path, monkeypatch):
    import magfit.batch.engines as engines

    monkeypatch.setattr(engines, "_work", _always_dies)
    names = [str(tmp_path / f"f{i}.csv") for i in range(50)]
    with pytest.raises(magfit.MagfitError, match="die on every file"):
        for _ in Pool(2, retries=0).results(names, Options()):
            pass
