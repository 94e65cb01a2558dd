"""Dask for campaigns: a client, and the loop that turns (spec, seed) tasks into rows.

* :func:`dask_client`: an embedded ``distributed.LocalCluster`` (one single-threaded worker
  *process* per core, so runs do not share an interpreter lock; no dashboard, and so no worker
  profiler), or the scheduler at
  ``tcp://HOST:PORT`` of a real cluster, whose workers need fdo-pin installed (nothing else: the
  robot travels with the task, :class:`~fdo_pin.campaigns.work.RobotSource`).
* :func:`run_rows`: one Dask task per run; each spec is scattered to every worker once and tasks
  carry only their seed. Failure semantics:

  - a lost worker costs only the tasks it held: the scheduler reschedules them on the others
    (``distributed.scheduler.allowed-failures`` times, default 3), and their rows come back;
  - a run that raises is a row with ``status = "failed"``, its seed and its message
    (:func:`~fdo_pin.campaigns.work.run_row`); a task Dask itself gives up on (a worker killed by
    the same task more than allowed) is recorded the same way, never dropped;
  - Ctrl-C cancels what is left; the rows finished so far have already been handed to ``on_row``.
"""

from __future__ import annotations

import contextlib
import logging
import os
import signal
import sys
import threading
from collections.abc import Callable, Iterator, Sequence

from ..errors import FdoPinError
from .work import RunSpec, failed_row, run_row

CONNECT_TIMEOUT_S = 10.0


def _distributed():
    try:
        import distributed
    except ImportError:
        raise FdoPinError("dask", "campaigns need the campaigns extra: python -m pip install -e '.[campaigns]'") from None
    for name in ("distributed", "tornado"):  # worker loss and shutdown are expected here, not news
        logging.getLogger(name).setLevel(logging.CRITICAL)
    return distributed


def check_cluster_options(scheduler: str | None, workers: int | None) -> None:
    """Refuse, in one line, what :func:`dask_client` would: the ``campaigns`` extra missing, or
    ``--workers`` with a ``--scheduler``. Called before anything is run or written."""
    _distributed()
    if scheduler is not None and workers is not None:
        raise FdoPinError("--workers", "sizes the embedded cluster; a --scheduler's cluster has its own workers")


@contextlib.contextmanager
def dask_client(scheduler: str | None = None, workers: int | None = None) -> Iterator:
    """A ``distributed.Client`` on ``scheduler`` (``tcp://HOST:PORT``), or on an embedded
    ``LocalCluster`` of ``workers`` processes (default: one per core) with one thread each and no
    dashboard; closed (and the local cluster stopped) on exit. The options are checked first
    (:func:`check_cluster_options`); an unreachable scheduler is one line."""
    check_cluster_options(scheduler, workers)
    distributed = _distributed()
    if scheduler is not None:
        try:
            client = distributed.Client(scheduler, timeout=CONNECT_TIMEOUT_S)
        except (OSError, TimeoutError, ValueError) as error:
            raise FdoPinError(scheduler, f"cannot reach the Dask scheduler ({error})") from None
        with client:
            yield client
        return
    import dask

    # Ctrl-C ignored while the workers start: they inherit it, so Ctrl-C stops the client's loop, not them.
    # Without a dashboard nobody reads the workers' statistical profiler; off, it stops costing 10–30 % of a run.
    with _ignoring_ctrl_c(), dask.config.set({"distributed.worker.profile.enabled": False}):
        cluster = distributed.LocalCluster(n_workers=workers or os.cpu_count() or 1, threads_per_worker=1,
                                           processes=True, dashboard_address=None, silence_logs=logging.CRITICAL)
    with cluster, distributed.Client(cluster) as client:
        yield client


@contextlib.contextmanager
def _ignoring_ctrl_c() -> Iterator[None]:
    """SIGINT ignored while the local workers are spawned (a child started with SIGINT ignored keeps
    ignoring it, Python and asyncio included); restored after. A no-op off the main thread."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def worker_count(client) -> int:
    """Workers connected to the client's scheduler now."""
    return len(client.scheduler_info()["workers"])


def run_rows(client, tasks: Sequence[tuple[RunSpec, int]], on_row: Callable[[int, dict], None], label: str) -> bool:
    """Run every ``(spec, seed)`` of ``tasks`` on the cluster and hand each row to
    ``on_row(task index, row)`` as it arrives (in completion order), with a progress bar on stderr
    when it is a terminal. Returns True when Ctrl-C stopped it (the rows handed over so far are all
    there is), else False."""
    from distributed import as_completed
    from tqdm import tqdm

    specs: dict[int, object] = {}
    for spec, _ in tasks:
        if id(spec) not in specs:
            specs[id(spec)] = client.scatter(spec, broadcast=True, hash=False)
    futures = {client.submit(run_row, specs[id(spec)], seed, pure=False): index for index, (spec, seed) in enumerate(tasks)}
    try:
        with tqdm(total=len(futures), desc=label, unit="run", file=sys.stderr, disable=not sys.stderr.isatty(),
                  leave=False) as bar:
            for future in as_completed(futures):
                index = futures[future]
                try:
                    row = future.result()
                except Exception as error:  # Dask gave the task up (KilledWorker, a lost connection)
                    row = failed_row(*tasks[index], f"task lost: {type(error).__name__}: {error}")
                future.release()
                on_row(index, row)
                bar.update()
    except KeyboardInterrupt:
        client.cancel(list(futures), force=True)
        return True
    return False
