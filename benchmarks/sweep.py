"""Sweep throughput: runs per second on an embedded Dask cluster of 1 and 2 workers, native plant
against the Python pinocchio plant, in one run.

Run: ``python benchmarks/sweep.py [ROBOT] [--native-runs N] [--pinocchio-runs M]`` (default UR5,
fdo-ntsmc, 200 and 8 random runs). Per (plant, workers): a fresh ``LocalCluster``; one untimed run
per worker first (imports, the controller built, the native library loaded: what a sweep pays once
per worker), then the timed sweep of N runs through :func:`fdo_pin.campaigns.sweep.sweep`, the same
path as ``fdo-pin sweep``. ``runs/s`` = N / wall time; ``speed-up`` against 1 worker of the same
plant; ``10,000 runs`` = 10⁴ / (runs/s), the steady cost of a 10,000-run sweep (add the few seconds
a cluster takes to start). ``ms/run`` is a run's own wall time (inside the worker), ``Dask ms/run``
what Dask adds to each: wall time × workers / runs − ms/run (scheduling, transfers, the client's
loop). A serial row (no Dask: ``run_row`` in this process) is the baseline.
"""

from __future__ import annotations

import argparse
import os
import time

from common import print_table

from fdo_pin.campaigns.cluster import dask_client
from fdo_pin.campaigns.sweep import sweep
from fdo_pin.campaigns.work import RunFamily, run_row
from fdo_pin.sim.runspec import RobotSource, RunSpec

BIG_SWEEP = 10_000


def main() -> None:
    """Print the throughput table (module docstring)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("robot", nargs="?", default="ur5")
    parser.add_argument("--controller", default="fdo-ntsmc")
    parser.add_argument("--native-runs", type=int, default=200)
    parser.add_argument("--pinocchio-runs", type=int, default=8)
    args = parser.parse_args()
    rows = []
    for plant, runs in (("native", args.native_runs), ("pinocchio", args.pinocchio_runs)):
        spec = RunFamily(RunSpec(RobotSource(args.robot), args.controller, plant=plant, backend="compiled"))
        run_row(spec, 0)  # warm: this process builds and loads everything once
        started = time.perf_counter()
        for seed in range(runs):
            run_row(spec, seed)
        serial = runs / (time.perf_counter() - started)
        rows.append({"plant": plant, "workers": "serial (no Dask)", "runs": runs, "wall s": runs / serial,
                     "runs/s": serial, "ms/run": 1e3 / serial, "Dask ms/run": "-", "speed-up": "-",
                     "10,000 runs": _duration(BIG_SWEEP / serial)})
        single = None
        for workers in (1, 2):
            with dask_client(workers=workers) as client:
                sweep(client, [spec], list(range(10**6, 10**6 + workers)))  # untimed: one run per worker
                rows_done, _, wall = sweep(client, [spec], list(range(runs)))
            rate = len(rows_done) / wall
            single = single or rate
            inside = 1e3 * sum(row["wall_time_s"] for row in rows_done) / len(rows_done)
            rows.append({"plant": plant, "workers": str(workers), "runs": runs, "wall s": wall, "runs/s": rate,
                         "ms/run": inside, "Dask ms/run": 1e3 * wall * workers / len(rows_done) - inside,
                         "speed-up": f"{rate / single:.2f}", "10,000 runs": _duration(BIG_SWEEP / rate)})
    print(f"{args.robot}, {args.controller}, random scenario (5 s at 1 kHz), {os.cpu_count()} cores, load average "
          f"{os.getloadavg()[0]:.2f} at the end")
    print_table(rows)


def _duration(seconds: float) -> str:
    return f"{seconds / 60:.1f} min" if seconds < 3600 else f"{seconds / 3600:.1f} h"


if __name__ == "__main__":
    main()
