"""Dask for campaigns: a client, and the loop that turns (run family, seed) tasks into rows.

* :func:`dask_client`: an embedded ``distributed.LocalCluster`` (one single-threaded worker
  *process* per core, so runs do not share an interpreter lock; no dashboard, and so no worker
  profiler; its HTTP server on a free local port, so that campaigns run side by side), or the
  scheduler at ``tcp://HOST:PORT`` of a real cluster, whose workers need fdo-pin installed (nothing
  else: the robot travels with the task, :class:`~fdo_pin.sim.runspec.RobotSource`). Every
  scheduler problem is one line within a bounded time: unreachable, silent
  (:data:`CONNECT_TIMEOUT_S`), no worker (:data:`WORKER_WAIT_S`), or lost mid-campaign.
* :func:`run_rows`: runs in batches of seeds, one Dask task each (:func:`batches`) carrying its
  run family (its robot a catalog name, or a URDF's and its sidecar's bytes: tens of kB for a URDF, sent once per
  batch; never scattered data, which is lost with the last worker holding it); a worker publishes
  each row as it finishes, so rows arrive one by one. Failure semantics:

  - a lost worker costs only the batches it held: the scheduler reschedules them on the others
    (``distributed.scheduler.allowed-failures`` times, default 3), and their rows come back (a row
    that arrived before its worker died is kept, never handed over twice);
  - a run that raises is a row with ``status = "failed"``, its seed and its message
    (:func:`~fdo_pin.campaigns.work.run_row`); a batch Dask itself gives up on (a worker killed by
    the same task more than allowed) is split into one task per run left, and a single run Dask
    gives up on is recorded the same way, never dropped;
  - Ctrl-C (or SIGTERM, :func:`interruptible`) cancels what is left, and so does a scheduler lost
    for :data:`CONNECT_TIMEOUT_S` or left without workers for :data:`WORKER_WAIT_S`; the rows
    finished so far have already been handed to ``on_row``.
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import queue
import signal
import sys
import threading
import time
import uuid
from collections.abc import Callable, Iterator, Sequence
from urllib.parse import urlsplit

from ..errors import FdoPinError
from .work import RunFamily, failed_row, run_batch

CONNECT_TIMEOUT_S = 10.0  # a scheduler that does not answer within this is refused (and one lost for this long)
WORKER_WAIT_S = 30.0  # a scheduler without a worker for this long: refused at the start, a stop later
POLL_S = 0.5  # how often run_rows looks at the scheduler while no row arrives
MAX_BATCH = 32  # runs per Dask task at most (:func:`batches`)
ROWS_TOPIC = "fdo-pin-rows"  # the Dask event topic rows are published on, each with its run_rows call's token
BATCHES_PER_WORKER = 4  # batches per worker at least, while that keeps one run per batch or more
INTERRUPTED = "interrupted"  # run_rows' stop reason for Ctrl-C or SIGTERM
LOST_SCHEDULER = "lost the connection to the Dask scheduler"
INSTALL_HINT = "pip install 'fdo-pin[campaigns]' (from a source tree: pip install -e '.[campaigns]')"
# Memory a campaign needs (measured with psutil's RSS here, distributed 2026.11): an embedded worker
# process after its first run, 137-139 MiB (paper_2dof, panda); a submitted task on the client and its
# embedded scheduler, 3.8 kB, and its row kept for the summary, 0.6 kB.
WORKER_BYTES = 256 * 2**20
RUN_BYTES = 8 * 2**10


def _distributed():
    try:
        import distributed
    except ImportError:
        raise FdoPinError("dask", f"campaigns need the campaigns extra: {INSTALL_HINT}") from None
    quiet = ("distributed", "tornado", "asyncio")  # their failures reach the user as fdo-pin's one line
    for name in [*quiet, *(name for name in logging.root.manager.loggerDict if name.startswith(quiet))]:
        logging.getLogger(name).setLevel(logging.CRITICAL + 1)  # distributed sets some children's levels itself
    return distributed


def check_cluster_options(scheduler: str | None, workers: int | None) -> None:
    """Refuse, in one line, what :func:`dask_client` would: the ``campaigns`` extra missing,
    ``--workers`` with a ``--scheduler``, an address that is not ``tcp://HOST:PORT``. Called
    before anything is run or written."""
    _distributed()
    if scheduler is not None and workers is not None:
        raise FdoPinError("--workers", "sizes the embedded cluster; a --scheduler's cluster has its own workers")
    if scheduler is not None:
        parts = urlsplit(scheduler if "://" in scheduler else f"tcp://{scheduler}")
        try:
            port = parts.port
        except ValueError:
            port = None
        if parts.scheme != "tcp":
            raise FdoPinError(scheduler, f"fdo-pin connects to tcp:// schedulers only, not {parts.scheme}:// "
                                         "(expected tcp://HOST:PORT)")
        if not parts.hostname or port is None or parts.path not in ("", "/"):
            raise FdoPinError(scheduler, "expected tcp://HOST:PORT")


def check_memory(needed_bytes: float, what: str, source: str) -> None:
    """Refuse, in one line and before anything starts, a campaign whose ``what`` needs more than the
    memory available now (:func:`fdo_pin.config.available_memory_bytes`)."""
    from ..config import available_memory_bytes

    available = available_memory_bytes()
    if available is not None and needed_bytes > available:
        raise FdoPinError(source, f"{what} need about {needed_bytes / 2**30:.3g} GiB of memory; "
                                  f"{available / 2**30:.3g} GiB are available")


@contextlib.contextmanager
def dask_client(scheduler: str | None = None, workers: int | None = None) -> Iterator:
    """A ``distributed.Client`` on ``scheduler`` (``tcp://HOST:PORT``) with at least one worker, or
    on an embedded ``LocalCluster`` of ``workers`` processes (default: one per core) with one thread
    each and no dashboard; closed (and the local cluster stopped) on exit. The options are checked
    first (:func:`check_cluster_options`); a scheduler that cannot be reached, does not answer
    within :data:`CONNECT_TIMEOUT_S` or has no worker within :data:`WORKER_WAIT_S` is one line."""
    check_cluster_options(scheduler, workers)
    distributed = _distributed()
    if scheduler is not None:
        client = _connect(distributed, scheduler)
        with client:
            try:
                client.wait_for_workers(1, timeout=WORKER_WAIT_S)
            except (TimeoutError, OSError) as error:
                raise FdoPinError(scheduler, f"the Dask scheduler has no worker (waited {WORKER_WAIT_S:g} s: "
                                             f"{type(error).__name__})") from None
            yield client
        return
    import dask

    # Without a dashboard nobody reads the workers' statistical profiler; off, it stops costing 10–30 % of a run.
    _start_forkserver()
    cluster = client = None
    try:
        with dask.config.set({"distributed.worker.profile.enabled": False,
                              "distributed.worker.multiprocessing-method": "forkserver"}), _deferring_ctrl_c():
            cluster = distributed.LocalCluster(n_workers=workers or os.cpu_count() or 1, threads_per_worker=1,
                                               processes=True, dashboard_address=None,
                                               scheduler_kwargs={"dashboard": False,
                                                                 "dashboard_address": "127.0.0.1:0"},
                                               silence_logs=logging.CRITICAL + 1)
            client = distributed.Client(cluster)
    except BaseException:  # Ctrl-C pressed while it started: said once all is up, then all is closed
        for started in (client, cluster):
            if started is not None:
                with contextlib.suppress(Exception):
                    started.close()
        raise
    with cluster, client:
        yield client


def _connect(distributed, scheduler: str):
    """A client on ``scheduler``, connected within :data:`CONNECT_TIMEOUT_S` or refused in one line.
    The client is made on a helper thread: a server that accepts and never speaks Dask can hold the
    handshake past the client's own timeout."""
    made: dict = {}

    def connect() -> None:
        try:
            made["client"] = distributed.Client(scheduler, timeout=CONNECT_TIMEOUT_S)
        except BaseException as error:  # handed to the main thread
            made["error"] = error

    thread = threading.Thread(target=connect, name="fdo-pin-connect", daemon=True)
    thread.start()
    thread.join(CONNECT_TIMEOUT_S + 2.0)
    if "client" in made:
        return made["client"]
    error = made.get("error")
    if error is None:
        raise FdoPinError(scheduler, f"the Dask scheduler did not answer within {CONNECT_TIMEOUT_S:g} s")
    if isinstance(error, (OSError, TimeoutError, ValueError, TypeError, RuntimeError)):
        raise FdoPinError(scheduler, f"cannot reach the Dask scheduler ({type(error).__name__}: {error})") from None
    raise error


def _start_forkserver() -> None:
    """Start multiprocessing's fork server (the embedded cluster's workers are forked from it) with
    SIGINT ignored for that moment only: it and every worker forked from it keep ignoring it, so
    Ctrl-C (sent by a terminal to the whole process group) stops the client, never the workers, and
    the client itself never ignores it, even while the cluster starts. A no-op off the main thread
    (the server then starts as multiprocessing starts it)."""
    from multiprocessing import forkserver

    if threading.current_thread() is not threading.main_thread():
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        forkserver.ensure_running()
    finally:
        signal.signal(signal.SIGINT, previous)


@contextlib.contextmanager
def _deferring_ctrl_c() -> Iterator[None]:
    """Ctrl-C inside is remembered and raised (``KeyboardInterrupt``) on the way out, so that what
    starts inside (a local cluster: its half-started workers cannot be closed cleanly) is whole when
    the interrupt is handled. A no-op off the main thread."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    pressed = []
    previous = signal.signal(signal.SIGINT, lambda signum, frame: pressed.append(signum))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
    if pressed:
        raise KeyboardInterrupt


@contextlib.contextmanager
def interruptible() -> Iterator[None]:
    """SIGTERM handled as Ctrl-C (a ``KeyboardInterrupt``) inside: a campaign stopped by ``kill``
    keeps and says what finished, as one stopped by Ctrl-C. A no-op off the main thread."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def terminated(signum, frame):
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, terminated)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def worker_count(client) -> int:
    """Workers connected to the client's scheduler now."""
    return len(client.scheduler_info()["workers"])


def batches(tasks: Sequence[tuple[RunFamily, int]], workers: int) -> list[list[int]]:
    """The task indexes of ``tasks`` grouped into batches: consecutive tasks of one family, at most
    :data:`MAX_BATCH` each and about :data:`BATCHES_PER_WORKER` batches per worker, so that every
    worker stays busy to the end while the scheduler handles far fewer tasks than runs."""
    size = max(1, min(MAX_BATCH, math.ceil(len(tasks) / (BATCHES_PER_WORKER * max(1, workers)))))
    groups: list[list[int]] = []
    for index, (family, _) in enumerate(tasks):
        if groups and len(groups[-1]) < size and tasks[groups[-1][0]][0] is family:
            groups[-1].append(index)
        else:
            groups.append([index])
    return groups


def run_rows(client, tasks: Sequence[tuple[RunFamily, int]], on_row: Callable[[int, dict], None],
             label: str) -> str | None:
    """Run every ``(family, seed)`` of ``tasks`` on the cluster and hand each row to
    ``on_row(task index, row)`` once, as it arrives (in completion order), with a progress bar on
    stderr when it is a terminal. Runs go in :func:`batches`; each row is published by the worker as
    it finishes (:func:`~fdo_pin.campaigns.work.run_batch`) and comes back again with its batch's
    result, whichever is first counts. A batch Dask gives up on is split into one task per run not
    yet handed over, so that only the run that kills its worker becomes a failed row. Returns why it
    stopped before every row came back (:data:`INTERRUPTED` for Ctrl-C or SIGTERM, else one line
    about the scheduler; the rows handed over so far are all there is), or None."""
    from distributed import wait
    from tqdm import tqdm

    token = uuid.uuid4().hex  # this call's rows; a row of an earlier call still running is not one of them
    arrived: queue.SimpleQueue = queue.SimpleQueue()
    futures: dict = {}
    handed: set[int] = set()
    try:
        client.subscribe_topic(ROWS_TOPIC, lambda event: arrived.put(event[1]))

        def submit(indexes: list[int]):
            future = client.submit(run_batch, tasks[indexes[0]][0], [tasks[i][1] for i in indexes], indexes,
                                   ROWS_TOPIC, token, pure=False)
            futures[future] = indexes
            return future

        pending = {submit(indexes) for indexes in batches(tasks, worker_count(client))}
        with tqdm(total=len(tasks), desc=label, unit="run", file=sys.stderr, disable=not sys.stderr.isatty(),
                  leave=False) as bar:

            def hand(index: int, row: dict) -> None:
                if index not in handed:
                    handed.add(index)
                    on_row(index, row)
                    bar.update()

            health = _Health(client)
            while pending:
                try:
                    done, pending = wait(pending, timeout=POLL_S, return_when="FIRST_COMPLETED")
                except TimeoutError:
                    done = set()
                except Exception:  # every future cancelled: the client lost its scheduler
                    _cancel(client, pending)
                    return LOST_SCHEDULER
                before = len(handed)
                with contextlib.suppress(queue.Empty):
                    while True:
                        sent_by, index, row = arrived.get_nowait()
                        if sent_by == token:
                            hand(index, row)
                for future in done:
                    indexes = futures.pop(future)
                    if future.cancelled():  # by the client itself, when it lost its scheduler
                        _cancel(client, pending)
                        return LOST_SCHEDULER
                    try:
                        rows = future.result()
                    except Exception as error:  # Dask gave the task up (KilledWorker, a lost connection)
                        if len(indexes) > 1:  # each run left alone: only the one that kills its worker fails
                            pending |= {submit([index]) for index in indexes if index not in handed}
                        else:
                            hand(indexes[0], failed_row(*tasks[indexes[0]], f"task lost: {type(error).__name__}: {error}"))
                    else:
                        for index, row in zip(indexes, rows):
                            hand(index, row)
                    future.release()
                problem = health.problem(len(handed) > before)
                if problem:
                    _cancel(client, pending)
                    return problem
    except KeyboardInterrupt:
        _cancel(client, list(futures))
        return INTERRUPTED
    except (OSError, TimeoutError) as error:  # the scheduler went while submitting
        return f"{LOST_SCHEDULER} ({type(error).__name__})"
    finally:
        with contextlib.suppress(Exception):
            client.unsubscribe_topic(ROWS_TOPIC)
    return None


def _cancel(client, futures) -> None:
    """Cancel ``futures``; a scheduler that has gone has nothing left to cancel."""
    with contextlib.suppress(Exception):
        client.cancel(list(futures), force=True)


class _Health:
    """Whether the cluster can still finish a campaign: its scheduler connected (back within
    :data:`CONNECT_TIMEOUT_S`), and at least one worker (back within :data:`WORKER_WAIT_S`)."""

    def __init__(self, client) -> None:
        self.client = client
        self._disconnected_since: float | None = None
        self._no_worker_since: float | None = None

    def problem(self, progressed: bool) -> str | None:
        """One line when the cluster has been unable to work too long, else None."""
        now = time.monotonic()
        if progressed:
            self._disconnected_since = self._no_worker_since = None
            return None
        if self.client.status != "running":
            self._disconnected_since = self._disconnected_since or now
            if now - self._disconnected_since > CONNECT_TIMEOUT_S:
                return f"{LOST_SCHEDULER} (no answer for {CONNECT_TIMEOUT_S:g} s)"
            return None
        self._disconnected_since = None
        try:
            workers = len(self.client.scheduler_info()["workers"])
        except Exception:  # the scheduler going as we ask: seen as disconnected on the next poll
            return None
        if workers:
            self._no_worker_since = None
            return None
        self._no_worker_since = self._no_worker_since or now
        if now - self._no_worker_since > WORKER_WAIT_S:
            return f"the Dask cluster has had no worker for {WORKER_WAIT_S:g} s"
        return None
