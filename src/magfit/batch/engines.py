r"""Where the files of a batch are processed: in this process, a process pool, or Dask.

Every engine takes the paths one at a time and yields each file's rows
(:func:`magfit.batch.tasks.process`) as soon as they are done, in the order they finish.
At most ``window`` files are in flight at once, so the driver's memory does not grow with
the number of files.

* :class:`Serial`: one file after the other in this process (``workers=1``).
* :class:`Pool`: a local :class:`concurrent.futures.ProcessPoolExecutor` of ``workers``
  processes (``forkserver`` start where available, one BLAS thread each). When a worker
  dies (killed, out of memory, a crash in a reader) the pool breaks; the files that were
  in flight are then rerun one at a time on a new pool, so only the file that kills a
  worker on its own is retried, up to ``retries`` times, before it becomes an error row.
  When three different files in a row each kill a worker on their own, the workers die
  whatever they do (they cannot start, no memory is left) and the run stops with an error.
* :class:`Dask`: a Dask distributed cluster. ``"local:N"`` starts a
  :class:`distributed.LocalCluster` of N single-threaded worker processes on 127.0.0.1
  without a dashboard, stopped at the end; any other value is a scheduler address
  (``tcp://host:8786``). The scheduler reschedules the tasks of a worker that dies
  (``distributed.scheduler.allowed-failures``); a file whose task killed too many workers
  becomes an error row. Workers read the files themselves, so paths must be valid on the
  workers (a shared file system, or fsspec URLs).
"""

from __future__ import annotations

import logging
import multiprocessing
import os
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from itertools import islice
from typing import Any

from magfit.batch.tasks import Options, process
from magfit.core.errors import InputError, MagfitError
from magfit.core.files import message_text
from magfit.core.threads import single_threaded

__all__ = ["Dask", "Engine", "Pool", "Serial", "make_engine"]

Rows = list[dict[str, Any]]

#: Different files in a row that each kill a pool worker on their own before the run stops:
#: then the workers die whatever they do (they cannot start, the machine is out of memory).
_DOOMED = 3

#: Seconds the driver waits for a result before it lets the writer flush an old part.
TICK = 1.0

_STATE: dict[str, Any] = {}

#: How pool workers start: a fork server where there is one (no threads of the driver are
#: copied into the workers), else spawn.
_START = "forkserver" if "forkserver" in multiprocessing.get_all_start_methods() else "spawn"


def _init_worker(opts: Options, done: frozenset[str] | None) -> None:
    _STATE["opts"], _STATE["done"] = opts, done


def _work(path: str) -> Rows:
    return _work_with(path, _STATE["opts"], _STATE["done"])


def _work_with(path: str, opts: Options, done: frozenset[str] | None) -> Rows:
    with single_threaded():
        return process(path, opts, done)


def _work_many(paths: list[str], opts: Options, done: frozenset[str] | None) -> list[Rows]:
    return [_work_with(path, opts, done) for path in paths]


def _died(path: str, attempts: int, how: str) -> Rows:
    return [{"path": path, "error": f"{how} {attempts} times while processing this file"}]


def _failed(path: str, exc: BaseException) -> Rows:
    text = message_text(" ".join(f"{type(exc).__name__}: {exc}".split()), 300)
    return [{"path": path, "error": f"the engine failed on this file: {text}"}]


class Engine:
    r"""Base class: :meth:`results` yields each file's rows as it finishes."""

    #: Files in flight at once.
    window: int = 1

    def results(
        self,
        paths: Iterable[str],
        opts: Options,
        done: frozenset[str] | None = None,
        tick: Callable[[], None] | None = None,
    ) -> Iterator[Rows]:
        r"""Process ``paths``; yield a list of rows per file, in completion order.

        Parameters
        ----------
        paths : iterable of str
            Consumed lazily, at most :attr:`window` ahead of the results.
        opts : Options
        done : frozenset of str, optional
            Content hashes to skip (``--resume``).
        tick : callable, optional
            Called about every :data:`TICK` seconds while waiting for results.
        """
        raise NotImplementedError


class Serial(Engine):
    r"""Every file in this process, one after the other."""

    def results(self, paths, opts, done=None, tick=None):
        for path in paths:
            yield _work_with(path, opts, done)


class Pool(Engine):
    r"""A local process pool of ``workers`` processes.

    Parameters
    ----------
    workers : int
        Processes (>= 1).
    retries : int
        Times a file that kills a worker on its own is rerun before it is an error row.
    window : int, optional
        Files in flight (default ``4 * workers``).
    """

    def __init__(self, workers: int, *, retries: int = 2, window: int | None = None) -> None:
        if workers < 1:
            raise InputError(f"--workers must be >= 1, got {workers}")
        self.workers = int(workers)
        self.retries = int(retries)
        self.window = int(window or 4 * self.workers)

    def _executor(self, opts: Options, done: frozenset[str] | None) -> ProcessPoolExecutor:
        return ProcessPoolExecutor(
            max_workers=self.workers,
            mp_context=multiprocessing.get_context(_START),
            initializer=_init_worker,
            initargs=(opts, done),
        )

    def results(self, paths, opts, done=None, tick=None):
        source = iter(paths)
        solo: deque[tuple[str, int]] = deque()  # in flight when a worker died: rerun alone
        executor = self._executor(opts, done)
        pending: dict[Any, tuple[str, int]] = {}
        doomed: set[str] = set()  # files that killed a worker alone since the last success
        try:
            while True:
                if len(doomed) >= _DOOMED:
                    raise MagfitError(
                        f"the worker processes die on every file ({len(doomed)} different "
                        "files in a row killed their worker): check that magfit imports in "
                        "a fresh process and that the machine has memory to spare"
                    )
                while not solo and len(pending) < self.window:
                    path = next(source, None)
                    if path is None:
                        break
                    pending[executor.submit(_work, path)] = (path, 0)
                if solo and not pending:
                    path, attempts = solo.popleft()
                    pending[executor.submit(_work, path)] = (path, attempts)
                if not pending:
                    return
                finished, _ = wait(pending, timeout=TICK, return_when=FIRST_COMPLETED)
                if tick is not None:
                    tick()
                broken = False
                alone = len(pending) == 1  # the only file in flight: it killed the worker
                for future in finished:
                    path, attempts = pending.pop(future)
                    try:
                        rows = future.result()
                    except BrokenProcessPool:
                        broken = True
                        if alone:
                            doomed.add(path)
                        if alone and attempts >= self.retries:
                            yield _died(path, attempts + 1, "a worker process died")
                        else:
                            solo.append((path, attempts + 1 if alone else attempts))
                    except Exception as exc:
                        yield _failed(path, exc)
                    else:
                        doomed.clear()
                        yield rows
                if broken:
                    for path, attempts in pending.values():
                        solo.append((path, attempts))
                    pending.clear()
                    executor.shutdown(wait=True, cancel_futures=True)
                    executor = self._executor(opts, done)
        finally:
            executor.shutdown(wait=True, cancel_futures=True)


class Dask(Engine):
    r"""A Dask distributed cluster: ``"local:N"`` (a LocalCluster) or a scheduler address.

    Files go to the cluster in tasks of ``chunk`` files: a Dask task costs milliseconds
    of scheduling (about 8 ms each on a busy two-core machine, more than many fits), so a
    chunk amortises it. A chunk whose worker died too often is split and its files rerun
    one per task, so only a file that kills workers on its own becomes an error row.

    Parameters
    ----------
    scheduler : str
        ``local:N`` or an address such as ``tcp://10.0.0.5:8786``.
    chunk : int
        Files per task (default 8).
    window : int, optional
        Files in flight (default ``2 × chunk ×`` the workers' threads).
    connect_timeout : float
        Seconds to wait for a scheduler address to answer.
    """

    def __init__(
        self,
        scheduler: str,
        *,
        chunk: int = 8,
        window: int | None = None,
        connect_timeout: float = 20.0,
    ) -> None:
        self.scheduler = scheduler
        self.connect_timeout = float(connect_timeout)
        self.local_workers = None
        if scheduler.startswith("local:"):
            text = scheduler.removeprefix("local:")
            if not text.isdigit() or int(text) < 1:
                raise InputError(f"--scheduler local:N needs N >= 1, got {message_text(text)}")
            self.local_workers = int(text)
        if chunk < 1:
            raise InputError(f"chunk must be >= 1, got {chunk}")
        self.chunk = int(chunk)
        self._window = window

    def _client(self):
        try:
            from distributed import Client, LocalCluster
        except ImportError:
            raise InputError("--scheduler needs Dask: pip install 'magfit[fleet]'") from None
        if self.local_workers is None:
            try:
                return Client(self.scheduler, timeout=self.connect_timeout), None
            except (OSError, TimeoutError, ValueError) as exc:
                raise InputError(
                    f"cannot reach the Dask scheduler {message_text(self.scheduler)}: {exc}"
                ) from None
        cluster = LocalCluster(
            n_workers=self.local_workers,
            threads_per_worker=1,
            processes=True,
            host="127.0.0.1",
            dashboard_address=None,
            silence_logs=logging.ERROR,
        )
        return Client(cluster), cluster

    def results(self, paths, opts, done=None, tick=None):
        from distributed import KilledWorker
        from distributed import wait as dask_wait

        client, cluster = self._client()
        try:
            threads = sum(client.nthreads().values()) or 1
            window = int(self._window or 2 * self.chunk * threads)
            done_ref = None
            if done is not None:  # one object on every worker (a bare set would be split)
                (done_ref,) = client.scatter([done], broadcast=True, hash=False)
            source = iter(paths)
            alone: deque[str] = deque()  # files of a chunk that killed workers: one per task
            pending: dict[Any, list[str]] = {}
            in_flight = 0
            while True:
                while in_flight < window:
                    batch = [alone.popleft()] if alone else list(islice(source, self.chunk))
                    if not batch:
                        break
                    future = client.submit(_work_many, batch, opts, done_ref, pure=False)
                    pending[future] = batch
                    in_flight += len(batch)
                if not pending:
                    return
                try:
                    finished = dask_wait(
                        list(pending), timeout=TICK, return_when="FIRST_COMPLETED"
                    ).done
                except TimeoutError:  # nothing finished within TICK
                    finished = set()
                if tick is not None:
                    tick()
                for future in finished:
                    batch = pending.pop(future)
                    in_flight -= len(batch)
                    try:
                        yield from future.result()
                    except KilledWorker:
                        if len(batch) > 1:
                            alone.extend(batch)
                        else:
                            yield _died(batch[0], 1 + _allowed_failures(), "a Dask worker died")
                    except Exception as exc:
                        for path in batch:
                            yield _failed(path, exc)
                    future.release()
        finally:
            client.close()
            if cluster is not None:
                cluster.close()


def _allowed_failures() -> int:
    import dask

    return int(dask.config.get("distributed.scheduler.allowed-failures", 3))


def make_engine(workers: int | None = None, scheduler: str | None = None) -> Engine:
    r"""The engine for ``--workers N`` / ``--scheduler ADDRESS``.

    Parameters
    ----------
    workers : int, optional
        Local processes; default the CPUs this process may use. ``1`` runs serially.
    scheduler : str, optional
        A Dask scheduler address or ``local:N`` (then ``workers`` must be ``None``).

    Returns
    -------
    Engine
    """
    if scheduler is not None:
        if workers is not None:
            raise InputError("--workers and --scheduler exclude each other")
        return Dask(scheduler)
    if workers is None:
        workers = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else 1
    if workers < 1:
        raise InputError(f"--workers must be >= 1, got {workers}")
    return Serial() if workers == 1 else Pool(workers)
