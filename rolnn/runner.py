"""The generic task runner: independent units of work (trainings, scorings, notebooks) as Dask tasks, on a
``LocalCluster`` of single-threaded worker processes by default or on a running scheduler (``address``), e.g. one
started by dask-jobqueue on a SLURM cluster::

    from dask_jobqueue import SLURMCluster
    cluster = SLURMCluster(cores=1, processes=1, memory="4GB", walltime="04:00:00")
    cluster.scale(jobs=20)
    run_units(units, address=cluster.scheduler_address)

It knows nothing of the systems: a unit is a callable with its arguments, a name for its results and the names of
the units it waits for. The systems' sweeps build their units (the pendulum's training groups,
:func:`rolnn.systems.pendulum.sweep.run_sweep`; the puppet's ablations) and :func:`run_each` runs one function per
task. Every unit's outcome is reported: its result, or its failure with the error; none is dropped.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

SINGLE_THREAD_ENV = {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1",
                     "NUMBA_NUM_THREADS": "1"}
"""The environment of a worker: one thread for torch, BLAS and numba. Numba reads NUMBA_NUM_THREADS once, at
import; a pool of two OpenMP threads left idle by ``numba.set_num_threads(1)`` still spins, and on a 2-core
machine with two workers it made every training step 2.5-3.5x slower (0.6-0.9 s against 0.23 s at batch 128,
measured)."""


def single_threaded() -> None:
    """Ask for one thread everywhere before torch or numba is imported in this process (a worker of a cluster the
    runner did not start). Where numba is already imported, NUMBA_NUM_THREADS is left alone: the kernels then run
    on as many numba threads as torch has (``kernels.set_threads``), one here."""
    for k, v in SINGLE_THREAD_ENV.items():
        if k != "NUMBA_NUM_THREADS" or "numba" not in sys.modules:
            os.environ.setdefault(k, v)


class Task(Protocol):
    """What :func:`run_each` needs of a task: a unique ``name`` and a ``key()`` of its definition (a hash: the
    Dask key, so that a changed task is a new one)."""

    name: str

    def key(self) -> str: ...


@dataclass
class Unit:
    """One Dask task: ``fn(*args)``, whose result is reported under each of ``names`` (a group of tasks that
    share one computation reports a dict name -> result, or name -> error string); it starts after the units
    named in ``waits``."""

    key: str
    fn: Callable[..., Any]
    args: tuple = ()
    names: tuple[str, ...] = ()
    waits: tuple[str, ...] = field(default_factory=tuple)


def _after(fn: Callable[..., Any], args: tuple, *_waited: object) -> Any:
    """``fn(*args)``; the extra arguments are the results of the units this one waits for (Dask starts a task once
    its arguments exist: that is the dependency)."""
    return fn(*args)


def run_units(units: Sequence[Unit], address: str | None = None, n_workers: int | None = None,
              grouped: bool = False) -> dict:
    """Run ``units`` on a LocalCluster of ``n_workers`` single-threaded processes (default one per core) or on the
    scheduler at ``address``. ``grouped``: a unit's result is a dict name -> result (an error string for a name
    that failed inside it). Returns ``{"results": {name: result}, "failures": {name: error}}``; every name of every
    unit appears in exactly one."""
    from dask.distributed import Client, LocalCluster, as_completed

    names = [n for u in units for n in u.names]
    if len(set(names)) != len(names):
        raise ValueError(f"task names must be unique, got {names}")
    index = {n: i for i, u in enumerate(units) for n in u.names}
    for i, u in enumerate(units):
        for w in u.waits:
            if w not in index or index[w] >= i:
                raise ValueError(f"{u.names} wait for {w!r}, which must be a task of an earlier unit")
    cluster = None
    if address is None:
        # dashboard on a free port: None does not switch it off (dask/distributed#8136), and a fixed 8787 fails
        # when a second run goes on beside the first
        cluster = LocalCluster(n_workers=n_workers or os.cpu_count() or 1, threads_per_worker=1, processes=True,
                               dashboard_address=":0", env=SINGLE_THREAD_ENV)
    client = Client(address if address is not None else cluster)
    results: dict[str, Any] = {}
    failures: dict[str, str] = {}
    try:
        futures: dict[object, Unit] = {}
        future_of: dict[str, object] = {}
        for u in units:
            waits = [future_of[w] for w in u.waits]
            fut = client.submit(_after, u.fn, u.args, *waits, key=u.key, pure=False)
            futures[fut] = u
            future_of.update({n: fut for n in u.names})
        for fut in as_completed(futures):
            unit = futures[fut]
            try:
                got = fut.result()
            except Exception as exc:  # noqa: BLE001 - every failure is reported with its tasks
                failures.update({n: f"{type(exc).__name__}: {exc}" for n in unit.names})
                continue
            if not grouped:
                results[unit.names[0]] = got
                continue
            for n in unit.names:
                (failures if isinstance(got[n], str) else results)[n] = got[n]
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    return {"results": results, "failures": failures}


def run_each(tasks: Sequence[Task], fn: Callable[[Any, str], Any], root: str, address: str | None = None,
             n_workers: int | None = None) -> dict:
    """``fn(task, root)`` for every task, each one Dask task (:func:`run_units`)."""
    label = getattr(fn, "__name__", "task")
    return run_units([Unit(f"rolnn-{label}-{t.name}-{t.key()[:12]}", fn, (t, str(root)), (t.name,)) for t in tasks],
                     address=address, n_workers=n_workers)
