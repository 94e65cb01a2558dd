"""Samples gathered into batches of a fixed time span, so that each log is written in bulk.

A :class:`BatchingSink` is a simulator sink (``begin`` / ``write`` / ``end``) that copies each sample
once into arrays sized for one batch and hands a full :class:`SampleBatch` to each of its
:class:`BatchWriter` s (MCAP and rerun). One batch is one MCAP chunk, so memory stays bounded by the span, whatever the run's length,
and a log cut short by a crash holds whole batches only.

The writers encode and write on one background thread, batch after batch in order, while the
simulation goes on (the native loop runs in C without Python's lock, so both cores work); at most
:data:`QUEUED_BATCHES` batches wait for it. ``end`` waits for every batch to be written before the
writers close, and raises there what a writer raised.
"""

from __future__ import annotations

import queue
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Protocol

import numpy as np

if TYPE_CHECKING:
    from ..sim.simulate import RunInfo

BATCH_SPAN_S = 0.25  # simulation time per batch (and per MCAP chunk)
QUEUED_BATCHES = 8  # batches waiting for the writers' thread at most (memory: 2 s of samples)
NS_PER_S = 1_000_000_000


@dataclass(frozen=True)
class SampleBatch:
    """Consecutive control samples: times and every signal, row k for sample k."""

    stamps_ns: np.ndarray  # (B,) int64 simulation time, ns
    signals: dict[str, np.ndarray]  # name -> (B, n), fdo_pin.sim.simulate.RunInfo.signals
    first_index: int  # index of row 0 in the whole run

    @property
    def size(self) -> int:
        """Number of samples B."""
        return self.stamps_ns.size


def stamps_from_seconds(t: np.ndarray) -> np.ndarray:
    """Simulation times (s) as int64 nanoseconds, rounded to nearest."""
    return np.rint(np.asarray(t, dtype=float) * NS_PER_S).astype(np.int64)


def batch_capacity(dt: float) -> int:
    """Samples per batch for control period ``dt`` (s): :data:`BATCH_SPAN_S` worth, at least 1."""
    return max(1, int(round(BATCH_SPAN_S / dt)))


def split_into_batches(stamps: np.ndarray, signals: dict[str, np.ndarray], capacity: int) -> list[SampleBatch]:
    """Cut a whole record (int64 ns stamps, signals (N, n)) into batches of ``capacity`` samples."""
    return [
        SampleBatch(stamps[start : start + capacity],
                    {name: values[start : start + capacity] for name, values in signals.items()}, start)
        for start in range(0, stamps.size, capacity)
    ]


class BatchWriter(Protocol):
    """One log file written in batches."""

    path: Path

    def open(self, info: RunInfo) -> None: ...

    def write_batch(self, batch: SampleBatch) -> None: ...

    def close(self, status: str) -> None: ...


class BatchingSink:
    """A simulator sink that buffers samples and writes them through ``writers`` a batch at a time, on a
    background thread (see the module docstring)."""

    def __init__(self, *writers: BatchWriter) -> None:
        self.writers = writers
        self.started = False  # the writer opened its file
        self.ended = False
        self._times: list[float] = []
        self._signals: dict[str, np.ndarray] = {}
        self._capacity = 1
        self._written = 0
        self._queue: queue.Queue[SampleBatch | None] = queue.Queue(maxsize=QUEUED_BATCHES)
        self._thread: threading.Thread | None = None
        self._failure: BaseException | None = None  # what a writer raised on the thread

    def begin(self, info: RunInfo) -> None:
        """Open the writer; batches span :data:`BATCH_SPAN_S` of simulation time."""
        self._capacity = batch_capacity(info.scenario.dt)
        for writer in self.writers:
            writer.open(info)
        self.started = True
        self._thread = threading.Thread(target=self._write_queued, name="fdo-pin run log", daemon=True)
        self._thread.start()

    def write(self, t: np.ndarray, samples: dict[str, np.ndarray]) -> None:
        """Copy consecutive samples (times (B,) s, each signal (B, n)); queue each batch as it fills."""
        done = 0
        while done < t.size:
            row = len(self._times)
            if row == 0:  # fresh arrays per batch: the writers' thread keeps the ones it was given
                self._signals = {name: np.empty((self._capacity, values.shape[1])) for name, values in samples.items()}
            take = min(self._capacity - row, t.size - done)
            self._times.extend(t[done : done + take].tolist())
            for name, values in samples.items():
                self._signals[name][row : row + take] = values[done : done + take]
            done += take
            if row + take == self._capacity:
                self._queue_buffered()

    def end(self, status: str) -> None:
        """Queue the partial last batch, wait until every batch is written, then close every writer with
        the run's ``status``; raise what a writer raised on the thread."""
        self.ended = True
        try:
            if self._times:
                self._queue_buffered()
        finally:
            if self._thread is not None:
                self._queue.put(None)
                self._thread.join()
                self._thread = None
            for writer in self.writers:
                writer.close(status)
        if self._failure is not None:
            raise self._failure

    def _queue_buffered(self) -> None:
        count = len(self._times)
        batch = SampleBatch(
            stamps_from_seconds(np.array(self._times)),
            {name: values[:count] for name, values in self._signals.items()},
            self._written,
        )
        self._times = []
        self._written += count
        if self._thread is None:  # not begun: nothing to write to
            return
        self._queue.put(batch)

    def _write_queued(self) -> None:
        """The writers' thread: write each queued batch until ``None``; after a failure, drop the rest."""
        while (batch := self._queue.get()) is not None:
            if self._failure is None:
                try:
                    for writer in self.writers:
                        writer.write_batch(batch)
                except BaseException as error:  # raised in the simulation's thread, by end()
                    self._failure = error
