"""Running a campaign's work units: in this process, in a local pool of one-thread numba
processes, or on a Dask cluster. Every runner hands each finished unit's rows to
``write(unit, rows)`` in this process, as the units finish."""

from __future__ import annotations

import contextlib
import copy
import os
import signal
import threading

from ..errors import ConfigError


#: The variables that set the BLAS libraries' thread counts (one in each pool worker)
BLAS_THREADS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")
#: The log memory each thread's units reuse (a unit's log is read into its records before
#: the thread runs the next; simulation.LogBuffer) -- per thread, for a Dask worker's threads
_LOCAL = threading.local()


def run_unit(unit: dict) -> list[dict]:
    """Run one work unit: trials ``first .. first + n - 1`` of one cell. A pure function of
    ``unit``; returns one flat record per trial with the campaign's columns first."""
    from ..simulation import LogBuffer
    from .metrics import campaign_records
    from .scenario import scenario_from_dict

    if getattr(_LOCAL, "log_buffer", None) is None:
        _LOCAL.log_buffer = LogBuffer()
    sc = scenario_from_dict(copy.deepcopy(unit["document"]), unit["where"])
    try:
        log = sc.run(trials=unit["n"], first=unit["first"], log_buffer=_LOCAL.log_buffer)
    except ValueError as exc:  # limits the scenario reader cannot see (e.g. the log size)
        if isinstance(exc, ConfigError):
            raise
        raise ConfigError(f"{unit['where']}: {exc}") from None
    rows = []
    for k, rec in enumerate(campaign_records(log, sc)):
        row = {"campaign": unit["campaign"], "cell": unit["cell"]}
        row.update(unit["columns"])
        row["trial"] = unit["first"] + k
        row["seed"] = unit["seed"]
        for key, v in rec.items():
            if key == "trial":
                continue
            if key in row:
                raise ConfigError(f"{unit['file']}: grid.{key}: the name "
                                  f"of a result column; name the entry otherwise")
            row[key] = v
        rows.append(row)
    return rows


@contextlib.contextmanager
def _environ(**values):
    old = {k: os.environ.get(k) for k in values}
    os.environ.update(values)
    try:
        yield
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _init_worker() -> None:
    """Pool initializer. ``NUMBA_NUM_THREADS`` is read when numba is imported, which
    happens while this function is unpickled in the child (it lives in this package), so
    the parent also sets it in the environment the children are spawned with; here it is
    set again for anything the worker starts, and numba is told to use one thread. Ctrl-C
    is the parent's to handle: it cancels the work and ends the workers."""
    os.environ["NUMBA_NUM_THREADS"] = "1"
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    import numba

    numba.set_num_threads(1)


def _worker_threads(_=None) -> tuple:
    """(NUMBA_NUM_THREADS as numba read it, numba's thread count, the BLAS thread settings
    OPENBLAS_NUM_THREADS, OMP_NUM_THREADS, MKL_NUM_THREADS) in this process."""
    import numba

    return (numba.config.NUMBA_NUM_THREADS, numba.get_num_threads(),
            *(os.environ.get(k) for k in BLAS_THREADS))


def _submit_all(workers: int, fn, items):
    """A "spawn" process pool of ``workers`` one-thread numba workers, ``fn`` submitted for
    every item: ``(pool, {future: item})``."""
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    ctx = mp.get_context("spawn")
    # the children read NUMBA_NUM_THREADS when they import numba: spawn them with it set
    # (submit starts the processes; the parent compiles nothing meanwhile); and one BLAS
    # thread each: their linear algebra is setup work, and OpenBLAS's idle threads spin for
    # a while after each call, taking a core from the other workers' kernels (Table 2: 1.04-
    # 1.13x the wall time, docs/performance.md)
    with _environ(NUMBA_NUM_THREADS="1", **dict.fromkeys(BLAS_THREADS, "1")):
        pool = ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_init_worker)
        futures = {pool.submit(fn, item): item for item in items}
    return pool, futures


def run_local(todo, workers, write):
    """Run the units ``todo`` in ``workers`` local processes (1: in this process)."""
    if workers <= 1:
        for unit in todo:
            write(unit, run_unit(unit))
        return
    from concurrent.futures import as_completed

    pool, futures = _submit_all(workers, run_unit, todo)
    try:
        for fut in as_completed(list(futures)):
            # let go of the future once its part is written: a finished future holds its rows,
            # and a large campaign's would otherwise all stay in memory until the end
            write(futures.pop(fut), fut.result())
            del fut
    except BaseException:
        for fut in futures:
            fut.cancel()
        procs = list(getattr(pool, "_processes", {}).values())
        pool.shutdown(wait=False, cancel_futures=True)
        for p in procs:  # a running chunk is lost anyway: do not wait for it
            with contextlib.suppress(Exception):
                p.terminate()
        for p in procs:
            with contextlib.suppress(Exception):
                p.join(5)
        raise
    pool.shutdown()


def run_dask(todo, client, write, key_prefix):
    """Run the units ``todo`` on the cluster of ``client`` (a ``dask.distributed.Client``),
    each under a key starting with ``key_prefix``."""
    from dask.distributed import as_completed

    futures = {}
    try:
        for u in todo:
            key = f"{key_prefix}-cell{u['cell']:04d}-{u['first']:06d}"
            futures[client.submit(run_unit, u, key=key, pure=False)] = u
        for fut in as_completed(list(futures)):
            rows = fut.result()
            write(futures.pop(fut), rows)
            fut.release()
    except BaseException:
        with contextlib.suppress(Exception):
            client.cancel(list(futures))
        raise
