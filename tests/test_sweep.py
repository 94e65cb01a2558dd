"""`fdo-pin sweep` on Dask: rows, failures, statistics, and a real scheduler with two workers, one
of them killed mid-sweep."""

from __future__ import annotations

import csv
import json
import math
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pyarrow.parquet as pq
import pytest
from test_output import strict_loads

from fdo_pin.campaigns import sweep as sweep_module
from fdo_pin.campaigns.results import check_new_file
from fdo_pin.campaigns.sweep import RowWriter, statistics, summarize
from fdo_pin.campaigns.work import ROW_COLUMNS, RunFamily, run_row
from fdo_pin.cli import main
from fdo_pin.errors import FdoPinError, OutputError
from fdo_pin.model.robot import load_robot
from fdo_pin.sim.runspec import RobotSource, RunSpec, clear_caches

DASK = Path(sys.executable).parent / "dask"
PAPER_SOURCE = RobotSource("paper_2dof")


def test_a_run_row_has_the_seed_what_was_drawn_and_the_worst_joint_figures():
    row = run_row(RunFamily(RunSpec(PAPER_SOURCE, "fdo-ntsmc"), scenario_settings={"duration": 2.0}), 5)
    assert row["status"] == "ok" and row["seed"] == 5 and set(row) == set(ROW_COLUMNS)
    assert 0.7 <= row["last_link_scale"] <= 1.3 and 0.0 <= row["friction_scale"] <= 3.0
    assert 0 < row["max_abs_error_steady"] <= row["max_abs_error_after_1s"] < 1.0
    assert math.isclose(row["chatter"], row["torque_hf_rms"] / 100.0)  # the paper arm's 100 N·m limit
    assert row["worker"] == "local"


def test_a_run_that_raises_or_diverges_is_a_failed_row_with_its_seed_and_message():
    refused = run_row(RunFamily(RunSpec(PAPER_SOURCE, "fdo-ntsmc", overrides={"sigma": 1e9}, source="gains.toml")), 3)
    assert refused["status"] == "failed" and refused["seed"] == 3
    assert "gains.toml" in refused["message"] and "sigma" in refused["message"]
    assert math.isnan(refused["rms_worst"])
    diverged = run_row(RunFamily(RunSpec(PAPER_SOURCE, "pd", overrides={"kp": 0.0, "kd": 0.0}),
                                 scenario_settings={"duration": 3.0}), 1)  # no feedback: the arm falls
    assert diverged["status"] == "failed" and diverged["message"].startswith("diverged")


def test_a_urdf_given_by_path_travels_with_the_task(tmp_path):
    from conftest import PAPER_URDF

    robot = load_robot(PAPER_URDF)
    source = RobotSource.of(str(PAPER_URDF), robot, {}, None)
    assert source.urdf == PAPER_URDF.read_bytes() and source.sidecar == PAPER_URDF.with_suffix(".toml").read_bytes()
    travelled = source.load()
    assert travelled.urdf_path != robot.urdf_path and np.allclose(travelled.armature, robot.armature)  # the sidecar came too


def test_statistics_and_summary_keep_failures_out_of_the_figures():
    assert statistics([1.0, 2.0, 3.0, 4.0]) == {"median": 2.5, "p95": pytest.approx(3.85), "worst": 4.0}
    assert statistics([]) == {"median": None, "p95": None, "worst": None}
    rows = [{"controller": "pd", "seed": s, "status": "ok", "message": "", "rms_worst": float(s),
             "max_abs_error_after_1s": 0.0, "torque_hf_rms": 0.0, "saturated_fraction": 0.0} for s in range(3)]
    rows.append({**rows[0], "seed": 9, "status": "failed", "message": "run stopped", "rms_worst": math.nan})
    rows.append({**rows[0], "seed": 5, "max_abs_error_after_1s": 0.0051})  # finished, not held within 5 mrad
    (entry,) = summarize(rows, ["pd"], tolerance=0.005)
    assert entry["runs"] == 5 and entry["failed"] == 1 and entry["failures"] == [{"seed": 9, "message": "run stopped"}]
    assert entry["held"] == 3 and entry["missed"] == [5, 9]  # what is not held: beyond the tolerance, or failed
    assert entry["figures"]["rms_worst"]["worst"] == 2.0


def test_the_default_tolerance_is_the_check_batterys_at_the_runs_period():
    from fdo_pin.campaigns.check import TASKS
    from fdo_pin.sim.metrics import tracking_tolerance as tolerance_at

    robot = load_robot("paper_2dof")
    for task in TASKS:
        scenario = task.scenario(robot)
        assert tolerance_at(scenario.dt) == task.tolerance(scenario) == 5e-3 * (scenario.dt / 1e-3) ** 2
    assert tolerance_at(1e-3) == 5e-3 and tolerance_at(2e-3) == 2e-2  # by hand


ROW = {**dict.fromkeys(ROW_COLUMNS, 0.5), "seed": 7, "controller": "pd", "status": "ok", "message": "", "worker": "w"}


def read_rows(path: Path) -> list[dict]:
    return pq.read_table(path).to_pylist() if path.suffix == ".parquet" else list(csv.DictReader(path.open()))


@pytest.mark.parametrize("suffix", [".csv", ".parquet"])
def test_rows_go_to_the_partial_name_and_appear_at_out_only_when_complete(tmp_path, suffix):
    path = tmp_path / f"rows{suffix}"
    writer = RowWriter(path)
    assert writer.partial == tmp_path / f"rows.partial{suffix}"
    writer.write(ROW)
    if suffix == ".csv":  # flushed per row: readable before the sweep ends
        assert list(csv.DictReader(writer.partial.open()))[0]["seed"] == "7"
    assert not path.exists()
    assert writer.finish(complete=True) == path and not writer.partial.exists()
    table = read_rows(path)
    assert len(table) == 1 and list(table[0]) == list(ROW_COLUMNS)
    with pytest.raises(FdoPinError, match="already exists"):
        check_new_file(path)
    stopped = RowWriter(tmp_path / f"stopped{suffix}")  # an interrupted sweep: its rows, under the partial name
    stopped.write(ROW)
    assert stopped.finish(complete=False) == tmp_path / f"stopped.partial{suffix}"
    assert not (tmp_path / f"stopped{suffix}").exists() and len(read_rows(stopped.partial)) == 1
    with pytest.raises(FdoPinError, match="an interrupted campaign's result"):  # a rerun does not bury it
        check_new_file(tmp_path / f"stopped{suffix}")
    kept = RowWriter(tmp_path / f"kept{suffix}")  # a sweep that fails: a file with rows stays, an empty one goes
    kept.write(ROW)
    assert not kept.abandon() and kept.partial.exists()
    empty = RowWriter(tmp_path / f"empty{suffix}")
    assert empty.abandon() and not empty.partial.exists()


@pytest.mark.parametrize("suffix", [".csv", ".parquet"])
def test_an_out_that_appears_during_the_sweep_is_never_overwritten_and_the_rows_are_kept(tmp_path, suffix):
    path = tmp_path / f"rows{suffix}"
    writer = RowWriter(path)
    writer.write(ROW)
    path.write_text("someone else's")
    with pytest.raises(OutputError, match="appeared while the campaign ran and is not overwritten"):
        writer.finish(complete=True)
    assert path.read_text() == "someone else's" and len(read_rows(writer.partial)) == 1


@pytest.mark.parametrize("suffix", [".csv", ".parquet"])
def test_a_full_disk_under_out_stops_the_writing_in_one_line_never_the_sweep(tmp_path, suffix, monkeypatch):
    import errno

    writer = RowWriter(tmp_path / f"rows{suffix}")
    for seed in range(3):
        writer.write({**ROW, "seed": seed})
    monkeypatch.setattr(sweep_module, "PARQUET_ROW_GROUP", 1)

    def full(*_, **__):
        raise OSError(errno.ENOSPC, "No space left on device")

    class FullDisk:  # the file, whose flush writes part of a row and then meets a full disk
        def __init__(self, handle):
            self.handle = handle

        def __getattr__(self, name):
            return getattr(self.handle, name)

        def flush(self):
            self.handle.flush()
            os.write(self.handle.fileno(), b"0.5,pd,o")
            full()

    if suffix == ".csv":
        writer._handle = FullDisk(writer._handle)
    else:
        monkeypatch.setattr(writer._parquet, "write_table", full)
    writer.write({**ROW, "seed": 3})
    writer.write({**ROW, "seed": 4})  # after the failure: not written, no second error
    where = writer.finish(complete=True)
    assert writer.problem.startswith("cannot be written (No space left on device); ")
    if suffix == ".csv":  # cut back to its last whole row: a valid CSV of the rows before the failure
        assert where == writer.partial and [row["seed"] for row in read_rows(where)] == ["0", "1", "2"]
        assert "keeps the first 3 rows" in writer.problem
    else:  # a torn Parquet file is unreadable: removed
        assert where is None and not writer.partial.exists() and "torn file was removed" in writer.problem
    assert not (tmp_path / f"rows{suffix}").exists()


def test_sweep_on_an_embedded_cluster_writes_rows_plots_and_strict_json(tmp_path, capfd):
    out = tmp_path / "rows.parquet"
    status = main(["sweep", "paper_2dof", "--runs", "6", "--controller", "fdo-ntsmc", "--controller", "ntsmc",
                   "--workers", "2", "--out", str(out), "--png", str(tmp_path / "png"), "--json", "--tolerance", "1"])
    document = strict_loads(capfd.readouterr().out)
    assert status == 0 and document["workers"] == 2 and document["completed"] == 12 and document["tolerance_rad"] == 1
    assert [c["held"] for c in document["controllers"]] == [6, 6]
    assert [c["controller"] for c in document["controllers"]] == ["fdo-ntsmc", "ntsmc"]
    fdo, ntsmc = document["controllers"]
    assert fdo["failed"] == ntsmc["failed"] == 0
    assert fdo["figures"]["rms_worst"]["median"] <= fdo["figures"]["rms_worst"]["p95"] <= fdo["figures"]["rms_worst"]["worst"]
    rows = pq.read_table(out).to_pylist()
    assert sorted((r["controller"], r["seed"]) for r in rows) == sorted((c, s) for c in ("fdo-ntsmc", "ntsmc")
                                                                       for s in range(6))
    assert sorted(p.name for p in (tmp_path / "png").iterdir()) == [
        "sweep_max_abs_error_after_1s.png", "sweep_rms_worst.png", "sweep_saturated_fraction.png",
        "sweep_torque_hf_rms.png"]


def test_sweep_refuses_bad_input_before_starting_a_cluster(tmp_path, capfd, monkeypatch):
    monkeypatch.setattr("fdo_pin.campaigns.cluster.CONNECT_TIMEOUT_S", 0.5)
    taken = tmp_path / "taken.csv"
    taken.write_text("x")
    bad_gains = tmp_path / "bad.toml"
    bad_gains.write_text("[controller]\nsigma = -1.0\n")
    for args, message in ((["--out", str(taken)], "already exists"), (["--out", str(tmp_path / "r.txt")], "must end in"),
                          (["--controller", "moon"], "unknown controller"), (["--config", str(bad_gains)], "sigma"),
                          (["--scheduler", "tcp://127.0.0.1:9"], "cannot reach the Dask scheduler")):
        assert main(["sweep", "paper_2dof", "--runs", "2", *args]) == 2
        out, err = capfd.readouterr()
        assert out == "" and message in err and len(err.strip().splitlines()) == 1
    assert taken.read_text() == "x"


def _cluster_must_not_start(*_, **__):
    raise AssertionError("a cluster was started for bad input")


@pytest.mark.parametrize("case", ["a read-only system folder", "a file in the path", "a file", "no matplotlib"])
def test_sweep_refuses_an_unusable_png_folder_before_any_run(tmp_path, capfd, monkeypatch, case):
    monkeypatch.setattr("fdo_pin.campaigns.cluster.dask_client", _cluster_must_not_start)
    (tmp_path / "afile").write_text("x")
    png, message = {"a read-only system folder": ("/sys/fdo-pin-plots", "cannot create the folder ("),
                    "a file in the path": (tmp_path / "afile" / "plots",
                                           f"cannot create the folder: {tmp_path / 'afile'} is not a folder"),
                    "a file": (tmp_path / "afile", "is not a folder"),
                    "no matplotlib": (tmp_path / "png", "writing plots needs matplotlib")}[case]
    if case == "a read-only system folder" and not Path("/sys").is_dir():
        pytest.skip("no /sys")
    if case == "no matplotlib":
        monkeypatch.setitem(sys.modules, "matplotlib", None)  # import matplotlib raises ImportError
    out = tmp_path / "rows.csv"
    assert main(["sweep", "paper_2dof", "--runs", "1", "--workers", "1", "--png", str(png), "--json",
                 "--out", str(out)]) == 2
    stdout, stderr = capfd.readouterr()
    assert stdout == "" and stderr.startswith(f"fdo-pin: {png}: {message}") and len(stderr.splitlines()) == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["afile"] and (tmp_path / "afile").read_text() == "x"
    assert not Path("/sys/fdo-pin-plots").exists()


@pytest.mark.parametrize("suffix", [".csv", ".parquet"])
def test_bad_cluster_options_leave_no_out_file(tmp_path, capfd, monkeypatch, suffix):
    monkeypatch.setattr("fdo_pin.campaigns.cluster.CONNECT_TIMEOUT_S", 0.5)
    out = tmp_path / f"rows{suffix}"
    for args, message in ((["--workers", "1"], "fdo-pin: --workers: sizes the embedded cluster"),
                          ([], "fdo-pin: tcp://127.0.0.1:9: cannot reach the Dask scheduler")):
        assert main(["sweep", "paper_2dof", "--runs", "2", *args, "--scheduler", "tcp://127.0.0.1:9",
                     "--out", str(out)]) == 2
        stdout, stderr = capfd.readouterr()
        assert stdout == "" and stderr.startswith(message) and len(stderr.splitlines()) == 1
        assert list(tmp_path.iterdir()) == []  # no header-only file that would refuse the rerun


def _free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def _wait_for(predicate, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.05)


def _listening(port: int) -> bool:
    with socket.socket() as probe:
        return probe.connect_ex(("127.0.0.1", port)) == 0


GATED_RUNS = """\
import os, time
from pathlib import Path

if "FDO_PIN_TEST_GATE" in os.environ:  # every Python process of the test: the sweep, its workers
    import fdo_pin.campaigns.work as work

    _gate, _free = Path(os.environ["FDO_PIN_TEST_GATE"]), int(os.environ["FDO_PIN_TEST_FREE_RUNS"])
    _run_row, _started = work.run_row, []

    def run_row(spec, seed):
        _started.append(seed)
        with open(f"{_gate}.started", "a") as started:  # one line per run started, from every process
            started.write(f"{seed}\\n")
        while len(_started) > _free and not _gate.exists():
            time.sleep(0.02)
        return _run_row(spec, seed)

    run_row.__qualname__ = "run_row"  # sent to the workers by reference: each runs its own gated copy
    run_row.__module__ = "fdo_pin.campaigns.work"
    work.run_row = run_row
"""


@pytest.fixture
def gated(tmp_path):
    """``(environment, gate)``: in processes started with the environment, each Python process runs
    its first ``FDO_PIN_TEST_FREE_RUNS`` runs at once and every later run only once ``gate`` exists,
    so that a test acts on events (rows written), never on how fast this machine runs."""
    folder = tmp_path / "gated"
    folder.mkdir()
    (folder / "sitecustomize.py").write_text(GATED_RUNS)
    gate = tmp_path / "gate"
    environment = {**os.environ, "FDO_PIN_TEST_GATE": str(gate),
                   "PYTHONPATH": os.pathsep.join([str(folder), *filter(None, [os.environ.get("PYTHONPATH")])])}
    return environment, gate


SAFETY_TIMEOUT_S = 600  # only against a hang: every wait below is for an event
# `fdo-pin` as a terminal starts it, Ctrl-C handled, whatever started the tests: a launcher that ignores
# SIGINT (a background job of a shell without job control) hands the ignore down, and Python keeps it.
WITH_CTRL_C = ("import runpy, signal, sys; signal.signal(signal.SIGINT, signal.default_int_handler); "
               "runpy.run_module('fdo_pin', run_name='__main__')")


@pytest.mark.slow
def test_sweep_on_a_real_cluster_loses_nothing_when_a_worker_dies(tmp_path, gated):
    from distributed import Client

    environment, gate = gated
    environment["FDO_PIN_TEST_FREE_RUNS"] = "1"  # each worker runs one row, then waits at the gate
    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    log = (tmp_path / "dask.log").open("w")
    processes = [subprocess.Popen([str(DASK), "scheduler", "--host", "127.0.0.1", "--port", str(port),
                                   "--no-dashboard"], stdout=log, stderr=log, env=environment)]
    out, runs = tmp_path / "rows.csv", 40
    try:
        _wait_for(lambda: _listening(port), SAFETY_TIMEOUT_S, "the scheduler")
        workers = [subprocess.Popen([str(DASK), "worker", address, "--nthreads", "1", "--no-nanny", "--no-dashboard",
                                     "--name", f"w{i}"], stdout=log, stderr=log, env=environment) for i in range(2)]
        processes += workers
        with Client(address, timeout=SAFETY_TIMEOUT_S) as client:  # both registered: the sweep's own wait for a
            client.wait_for_workers(2, timeout=SAFETY_TIMEOUT_S)  # worker (30 s) never races their start
        sweep = subprocess.Popen([sys.executable, "-m", "fdo_pin", "sweep", "paper_2dof", "--runs", str(runs),
                                  "--scheduler", address, "--tolerance", "1", "--out", str(out), "--json"],
                                 stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=environment)
        processes.append(sweep)
        partial = tmp_path / "rows.partial.csv"

        def rows() -> list[dict]:
            return list(csv.DictReader(partial.open())) if partial.exists() else []

        _wait_for(lambda: len({row["worker"] for row in rows()}) == 2, SAFETY_TIMEOUT_S, "a row from each worker")
        before = rows()
        workers[0].send_signal(signal.SIGKILL)  # mid-task: it holds a run at the gate
        workers[0].wait()
        gate.touch()
        stdout, stderr = sweep.communicate(timeout=SAFETY_TIMEOUT_S)
    finally:
        for process in processes:
            process.kill()
            process.wait()
        log.close()
    assert sweep.returncode == 0, stderr
    assert len(before) == 2  # the worker died mid-sweep, with 38 runs left
    document = json.loads(stdout)
    assert document["completed"] == runs and document["controllers"][0]["failed"] == 0
    final = list(csv.DictReader(out.open()))
    assert sorted(int(row["seed"]) for row in final) == list(range(runs))  # every run came back, once
    assert all(row["status"] == "ok" for row in final) and not partial.exists()
    assert len({row["worker"] for row in final}) == 2  # both did work; the survivor finished the rest


def test_sim_with_the_seed_reproduces_a_sweep_row_exactly(capfd):
    row = run_row(RunFamily(RunSpec(PAPER_SOURCE, "fdo-ntsmc")), 17)
    assert main(["sim", "paper_2dof", "--scenario", "random", "--seed", "17", "--no-log", "--json"]) == 0
    summary = strict_loads(capfd.readouterr().out)
    assert max(summary["max_abs_error_after_1s"]) == row["max_abs_error_after_1s"]
    assert max(summary["torque_hf_rms"]) == row["torque_hf_rms"] and max(summary["rms"]) == row["rms_worst"]


@pytest.mark.slow
@pytest.mark.parametrize("how", [signal.SIGINT, signal.SIGTERM])
def test_ctrl_c_stops_the_sweep_and_keeps_the_rows_done(tmp_path, gated, how):
    environment, _ = gated  # the gate never opens: the sweep cannot finish before it is stopped
    environment["FDO_PIN_TEST_FREE_RUNS"] = "2"
    out = tmp_path / "rows.csv"
    partial = tmp_path / "rows.partial.csv"
    sweep = subprocess.Popen([sys.executable, "-c", WITH_CTRL_C, "sweep", "paper_2dof", "--runs", "200", "--workers",
                              "2", "--out", str(out), "--json"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                             text=True, start_new_session=True, env=environment)
    try:
        _wait_for(lambda: partial.exists() and len(partial.read_text().splitlines()) > 3, SAFETY_TIMEOUT_S,
                  "three rows")
        if how == signal.SIGINT:
            os.killpg(sweep.pid, signal.SIGINT)  # what Ctrl-C in a terminal does: the whole process group
        else:
            sweep.send_signal(signal.SIGTERM)  # what `kill` does: the client only
        stdout, stderr = sweep.communicate(timeout=SAFETY_TIMEOUT_S)
    finally:
        sweep.kill()
    assert sweep.returncode == 130
    assert "Traceback" not in stderr  # the local workers ignore Ctrl-C; only the client stops
    document = json.loads(stdout)
    rows = list(csv.DictReader(partial.open()))
    assert document["interrupted"] and document["stopped"] == "interrupted"
    assert 3 <= document["completed"] == len(rows) <= 4  # two runs per worker, then the gate
    assert document["out"] == str(partial) and not out.exists()  # the path asked for: only for a whole sweep


def test_ctrl_c_while_the_cluster_starts_is_one_line(tmp_path):
    script = ("import os, signal, sys\n"
              "from fdo_pin.cli import main\n"
              "import distributed\n"
              "start = distributed.LocalCluster\n"
              "def interrupted(*args, **kwargs):\n"
              "    os.kill(os.getpid(), signal.SIGINT)  # Ctrl-C as the workers start\n"
              "    return start(*args, **kwargs)\n"
              "distributed.LocalCluster = interrupted\n"
              "sys.exit(main(sys.argv[1:]))\n")
    result = subprocess.run([sys.executable, "-c", script, "sweep", "paper_2dof", "--runs", "2", "--workers", "1",
                             "--out", str(tmp_path / "rows.csv")], capture_output=True, text=True,
                            timeout=SAFETY_TIMEOUT_S)
    assert result.returncode == 130 and result.stderr == "fdo-pin: interrupted\n", result.stderr
    assert list(tmp_path.iterdir()) == []


def test_a_campaign_runs_on_the_configs_drive_with_gains_designed_for_it():
    """A spec's [hardware] reaches every run (over the sidecar's, key by key): the row is the run
    `sim` gives on that drive, with the observer's command delay the design asks for."""
    from dataclasses import replace

    from fdo_pin.campaigns.work import build_scenario
    from fdo_pin.config import RunConfig
    from fdo_pin.experiment import run
    from fdo_pin.model.hardware import Hardware
    from fdo_pin.sim.scenarios import make_scenario

    robot = load_robot("paper_2dof")
    drive = {"latency_s": 2e-3, "velocity": "difference", "encoder_bits": 16}
    family = RunFamily(RunSpec(RobotSource.of("paper_2dof", robot, {}, None), "fdo-ntsmc",
                             hardware=RunConfig(hardware=drive).hardware_for(robot)), "stress")
    assert build_scenario(family, robot, 0).hardware == Hardware(**drive)
    row = run_row(family, 0)
    direct = run(robot, "fdo-ntsmc", replace(make_scenario(robot, "stress"), hardware=Hardware(**drive)),
                 plant="native").summary
    assert row["status"] == "ok" and row["max_abs_error_after_1s"] == max(direct["max_abs_error_after_1s"])
    ideal = run_row(replace(family, spec=replace(family.spec, hardware=Hardware())), 0)
    assert ideal["max_abs_error_after_1s"] != row["max_abs_error_after_1s"]


def test_runs_go_in_batches_of_one_spec_about_four_per_worker_and_at_most_32():
    from fdo_pin.campaigns.cluster import batches

    one, two = RunFamily(RunSpec(PAPER_SOURCE, "fdo-ntsmc")), RunFamily(RunSpec(PAPER_SOURCE, "pd"))
    # 20 runs on 2 workers: ceil(20 / (4 × 2)) = 3 per batch
    assert batches([(one, seed) for seed in range(20)], 2) == [[0, 1, 2], [3, 4, 5], [6, 7, 8], [9, 10, 11],
                                                               [12, 13, 14], [15, 16, 17], [18, 19]]
    # a batch never mixes specs: 3 of one, 3 of the other, in task order
    assert batches([(one, 0), (one, 1), (one, 2), (two, 0), (two, 1), (two, 2)], 1) == [[0, 1], [2], [3, 4], [5]]
    assert [len(batch) for batch in batches([(one, seed) for seed in range(10_000)], 2)] == [32] * 312 + [16]
    assert batches([(one, 0), (one, 1)], 8) == [[0], [1]]


KILLING_RUN = """\
import os

if "FDO_PIN_TEST_KILL_SEED" in os.environ:  # the workers: the run of that seed kills its process
    import fdo_pin.campaigns.work as work

    _run_row, _seed = work.run_row, int(os.environ["FDO_PIN_TEST_KILL_SEED"])

    def run_row(spec, seed):
        if seed == _seed:
            os._exit(1)
        return _run_row(spec, seed)

    run_row.__qualname__ = "run_row"
    run_row.__module__ = "fdo_pin.campaigns.work"
    work.run_row = run_row
"""


@pytest.mark.slow
def test_a_run_that_kills_its_worker_fails_alone_and_its_batch_mates_come_back(tmp_path):
    folder = tmp_path / "killing"
    folder.mkdir()
    (folder / "sitecustomize.py").write_text(KILLING_RUN)
    # Dask gives a task up at the first death, and each worker holds only the task it runs (no bystander dies)
    environment = {**os.environ, "FDO_PIN_TEST_KILL_SEED": "4", "DASK_DISTRIBUTED__SCHEDULER__ALLOWED_FAILURES": "0",
                   "DASK_DISTRIBUTED__SCHEDULER__WORKER_SATURATION": "1.0",
                   "PYTHONPATH": os.pathsep.join([str(folder), *filter(None, [os.environ.get("PYTHONPATH")])])}
    out = tmp_path / "rows.csv"
    result = subprocess.run([sys.executable, "-m", "fdo_pin", "sweep", "paper_2dof", "--runs", "24", "--workers", "2",
                             "--tolerance", "1", "--out", str(out), "--json"], capture_output=True, text=True,
                            env=environment, timeout=SAFETY_TIMEOUT_S)
    assert result.returncode == 1, result.stderr  # a run failed
    rows = {int(row["seed"]): row for row in csv.DictReader(out.open())}
    assert sorted(rows) == list(range(24))  # 24 runs in batches of 3: seed 4 shares its batch with 3 and 5
    assert [seed for seed, row in rows.items() if row["status"] != "ok"] == [4]
    assert rows[4]["message"].startswith("task lost: KilledWorker")
    assert json.loads(result.stdout)["controllers"][0]["failed"] == 1


def test_a_batch_designs_the_gains_once_and_its_rows_are_the_runs_alone(monkeypatch):
    import fdo_pin.campaigns.work as work
    import fdo_pin.control.gains as gains

    family = RunFamily(RunSpec(PAPER_SOURCE, "fdo-ntsmc"), scenario_settings={"duration": 1.5})
    alone = []
    for seed in (3, 4, 5):
        clear_caches()
        alone.append(run_row(family, seed))
    clear_caches()
    designs = []
    design = gains.controller_values
    monkeypatch.setattr(gains, "controller_values", lambda *args: designs.append(args) or design(*args))
    batch = work.run_batch(family, [3, 4, 5], [0, 1, 2], None)
    assert len(designs) == 1  # three runs, one design
    figures = [*work.DRAWN_COLUMNS, *work.FIGURE_COLUMNS, "seed", "status"]
    assert [[row[key] for key in figures] for row in batch] == [[row[key] for key in figures] for row in alone]
    assert len({row["max_abs_error_after_1s"] for row in batch}) == 3  # three different runs


class _Future:
    """A finished task: its rows, or the error Dask gave it up with."""

    def __init__(self, rows=None, error=None, cancelled=False):
        self.rows, self.error, self.was_cancelled, self.released = rows, error, cancelled, False

    def cancelled(self):
        return self.was_cancelled

    def result(self):
        if self.error is not None:
            raise self.error
        return self.rows

    def release(self):
        self.released = True


class _Client:
    """A scheduler with ``workers`` workers that runs a task at once: a batch holding ``killer`` publishes
    the rows before it (and a row of the previous call, under its token), then is given up; the others
    return their rows. ``wait`` hands back the oldest pending task, after the errors of ``waits``."""

    status = "running"

    def __init__(self, killer=None, workers=1, waits=()):
        self.killer, self.workers, self.waits = killer, workers, list(waits)
        self.submitted, self.specs, self.tokens, self.futures, self.topics, self.cancelled = [], [], [], [], {}, []

    def scheduler_info(self):
        return {"workers": {f"tcp://w{i}": {} for i in range(self.workers)}}

    def subscribe_topic(self, topic, handler):
        self.topics[topic] = handler

    def unsubscribe_topic(self, topic):
        del self.topics[topic]
        raise OSError("the scheduler went")  # said by nobody: the rows are in

    def submit(self, function, spec, seeds, indexes, topic, token, pure=True):
        assert function.__name__ == "run_batch" and not pure and len(seeds) == len(indexes)
        assert len(self.submitted) < 50, "resubmitting without end"
        self.submitted.append(list(indexes))
        self.specs.append(spec)
        if token not in self.tokens:
            self.tokens.append(token)
        rows = [{"seed": seed, "status": "ok", "index": index} for index, seed in zip(indexes, seeds)]
        if self.killer in seeds:
            for row in rows[:seeds.index(self.killer)]:
                self.topics[topic]((0.0, [token, row["index"], row]))
            earlier = self.tokens[-2] if len(self.tokens) > 1 else "an earlier call"
            self.topics[topic]((0.0, [earlier, indexes[-1], {"seed": -1}]))
            future = _Future(error=RuntimeError("worker died"))
        else:
            future = _Future(rows)
        self.futures.append(future)
        return future

    def wait(self, pending, timeout, return_when):
        from fdo_pin.campaigns.cluster import POLL_S

        assert timeout == POLL_S and return_when == "FIRST_COMPLETED"
        if self.waits:
            raise self.waits.pop(0)
        oldest = min(pending, key=self.futures.index)
        return {oldest}, set(pending) - {oldest}

    def cancel(self, futures, force=False):
        self.cancelled.append((list(futures), force))


def test_a_lost_batch_is_split_into_the_runs_not_yet_handed_and_a_lost_run_is_a_failed_row(monkeypatch):
    """6 runs on one worker go in batches of ceil(6/4) = 2; the batch of seeds 12 and 13 publishes 12's
    row, then dies with 13: only 13 is sent again, alone, and dies again: its row is failed with the
    loss, while the batch after it still comes back; every row is handed over once, none of another
    call's (run twice: the second call ignores the first's row)."""
    import distributed

    from fdo_pin.campaigns.cluster import run_rows

    spec = RunFamily(RunSpec(PAPER_SOURCE, "pd"))
    client = _Client(killer=13, waits=[TimeoutError()])  # a first poll with nothing done
    monkeypatch.setattr(distributed, "wait", client.wait)
    for call in range(2):
        handed = []
        stopped = run_rows(client, [(spec, seed) for seed in range(10, 16)],
                           lambda index, row: handed.append((index, row)), "test")
        assert stopped is None and client.topics == {} and client.cancelled == []
        assert client.submitted == [[0, 1], [2, 3], [4, 5], [3]] * (call + 1)
        assert sorted(index for index, _ in handed) == [0, 1, 2, 3, 4, 5]
        rows = dict(handed)
        assert [rows[index]["seed"] for index in range(6)] == list(range(10, 16))
        assert rows[3]["status"] == "failed" and rows[3]["message"] == "task lost: RuntimeError: worker died"
        assert [row["status"] for index, row in sorted(rows.items()) if index != 3] == ["ok"] * 5
    assert all(future.released for future in client.futures) and all(sent is spec for sent in client.specs)
    assert len(client.tokens) == 2


def test_run_rows_draws_its_progress_on_a_terminal_only_and_clears_it(monkeypatch, capsys):
    import io

    import distributed
    from tqdm import tqdm

    from fdo_pin.campaigns.cluster import run_rows

    class Terminal(io.StringIO):
        def isatty(self):
            return True

    spec, client = RunFamily(RunSpec(PAPER_SOURCE, "pd")), _Client()
    monkeypatch.setattr(distributed, "wait", client.wait)
    assert run_rows(client, [(spec, seed) for seed in range(3)], lambda index, row: None, "sweeping") is None
    assert capsys.readouterr().err == ""  # not a terminal: no bar
    terminal = Terminal()
    monkeypatch.setattr(sys, "stderr", terminal)
    monkeypatch.setattr(tqdm, "monitor_interval", 0)  # no monitor thread left behind (a fork of this process would inherit its lock)
    assert run_rows(client, [(spec, seed) for seed in range(3)], lambda index, row: None, "sweeping") is None
    drawn = terminal.getvalue()
    assert "sweeping:" in drawn and "0/3" in drawn and "run/s" in drawn
    *_, last, end = drawn.split("\r")
    assert last.strip() == "" and end == ""  # the bar is wiped at the end, not left behind


@pytest.mark.parametrize("how", ["lost", "cancelled", "no worker", "ctrl-c", "submit"])
def test_run_rows_stops_in_one_line_and_cancels_what_is_left(monkeypatch, how):
    """A wait that raises (every future cancelled), a future the client cancelled itself, a cluster
    without a worker for more than 30 s (the clock moves 10 s a poll), Ctrl-C, a scheduler gone while
    submitting: one line, and what is pending is cancelled (forced)."""
    import distributed

    import fdo_pin.campaigns.cluster as cluster

    spec = RunFamily(RunSpec(PAPER_SOURCE, "pd"))
    waits = {"lost": [RuntimeError("cancelled")], "ctrl-c": [KeyboardInterrupt()],
             "no worker": [TimeoutError()] * 6}.get(how, [])
    client = _Client(workers=0 if how == "no worker" else 2, waits=waits)
    if how == "cancelled":
        submit = client.submit
        client.submit = lambda *args, **kwargs: (future := submit(*args, **kwargs), setattr(
            future, "was_cancelled", len(client.futures) == 1))[0]
    if how == "submit":
        client.submit = lambda *args, **kwargs: (_ for _ in ()).throw(OSError("gone"))
    clock = iter(range(0, 1000, 10))
    monkeypatch.setattr(cluster, "time", SimpleNamespace(monotonic=lambda: float(next(clock))))  # its clock alone
    monkeypatch.setattr(distributed, "wait", client.wait)
    stopped = cluster.run_rows(client, [(spec, seed) for seed in range(16)], lambda index, row: None, "test")
    expected = {"lost": cluster.LOST_SCHEDULER, "cancelled": cluster.LOST_SCHEDULER, "ctrl-c": cluster.INTERRUPTED,
                "no worker": "the Dask cluster has had no worker for 30 s", "submit": f"{cluster.LOST_SCHEDULER} (OSError)"}
    assert stopped == expected[how]
    if how == "submit":
        return
    ((futures, force),) = client.cancelled
    left = client.futures[1:] if how == "cancelled" else client.futures
    assert force and sorted(map(id, futures)) == sorted(map(id, left)) and len(left) >= 1


def test_rows_arriving_keep_a_campaign_going_while_the_scheduler_lists_no_worker(monkeypatch):
    """Progress resets the no-worker clock: 8 batches (two specs in turn: one run each) over 80 s of a
    scheduler listing none, every poll bringing a row, finish."""
    import distributed

    import fdo_pin.campaigns.cluster as cluster

    specs = (RunFamily(RunSpec(PAPER_SOURCE, "pd")), RunFamily(RunSpec(PAPER_SOURCE, "fdo-ntsmc")))
    client = _Client(workers=0)
    clock = iter(range(0, 1000, 10))
    monkeypatch.setattr(cluster, "time", SimpleNamespace(monotonic=lambda: float(next(clock))))  # its clock alone
    monkeypatch.setattr(distributed, "wait", client.wait)
    handed = []
    assert cluster.run_rows(client, [(specs[seed % 2], seed) for seed in range(8)],
                            lambda index, row: handed.append(index), "test") is None
    assert sorted(handed) == list(range(8)) and client.cancelled == [] and len(client.submitted) == 8


def test_a_batch_publishes_each_row_under_its_token_and_index_and_returns_them_in_order(monkeypatch):
    """On a worker, run_batch publishes ``[token, index, row]`` on the topic as each run ends; a row
    msgpack cannot carry (TypeError) comes with the result only; off a worker, or without a topic,
    nothing is published."""
    import fdo_pin.campaigns.work as work

    published = []

    class Worker:
        def log_event(self, topic, message):
            if message[1] == 8:
                raise TypeError("cannot serialize")
            published.append((topic, message))

    spec = RunFamily(RunSpec(PAPER_SOURCE, "pd"))
    monkeypatch.setattr(work, "run_row", lambda given, seed: {"seed": seed} if given is spec else {})
    monkeypatch.setattr(work, "_current_worker", lambda: Worker())
    rows = work.run_batch(spec, [3, 1, 2], [7, 8, 9], "topic", "tok")
    assert rows == [{"seed": 3}, {"seed": 1}, {"seed": 2}]
    assert published == [("topic", ["tok", 7, {"seed": 3}]), ("topic", ["tok", 9, {"seed": 2}])]
    assert all(type(message[1]) is int for _, message in published)
    published.clear()
    assert work.run_batch(spec, [5], [0], "topic") == [{"seed": 5}] and published == [("topic", ["", 0, {"seed": 5}])]
    published.clear()
    assert work.run_batch(spec, [5], [0], None) == [{"seed": 5}] and published == []
    monkeypatch.setattr(work, "_current_worker", lambda: None)
    assert work.run_batch(spec, [5], [0], "topic") == [{"seed": 5}] and published == []


def test_the_design_cache_keys_on_the_spec_the_period_and_the_drive_holds_64_and_hands_out_copies(monkeypatch):
    """One design per (spec, period, drive): the same three share it, another period, drive or spec
    gets its own; a caller changing its copy leaves the cached one; at 64 designs the cache starts
    afresh (the 65th is then alone)."""
    from dataclasses import replace

    import fdo_pin.control.gains as gains
    import fdo_pin.sim.runspec as runspec
    from fdo_pin.control.design import operating_range
    from fdo_pin.model.hardware import Hardware

    designs, given = [], []

    def design(given_robot, controller, dt, overrides, source, where, hardware):
        assert given_robot is robot and controller.name == "pd"
        designs.append((dt, hardware))
        given.append((overrides, source, None if where is None else where.velocity_max.tolist()))
        return {"k": np.array([dt])}

    monkeypatch.setattr(gains, "controller_values", design)
    monkeypatch.setattr(runspec, "_DESIGNS", {})
    robot, late = load_robot("paper_2dof"), Hardware(latency_s=1e-3)
    spec = RunSpec(robot, "pd")

    def designed(spec, dt, hardware=Hardware()):
        return runspec.resolve_run(replace(spec, hardware=hardware), dt).values

    first = designed(spec, 1e-3)
    first["k"] = "changed"
    assert designed(spec, 1e-3) == {"k": np.array([1e-3])} and len(designs) == 1
    narrow = RunSpec(robot, "pd", overrides={"kp": 1.0}, where=operating_range(robot, {"velocity_max": 0.5}, "c.toml"),
                     source="c.toml")
    designed(spec, 2e-3), designed(spec, 1e-3, late), designed(narrow, 1e-3)
    assert designs == [(1e-3, Hardware()), (2e-3, Hardware()), (1e-3, late), (1e-3, Hardware())]
    assert given[0] == ({}, "config", None) and given[-1] == ({"kp": 1.0}, "c.toml", [0.5, 0.5])
    with pytest.raises(FdoPinError, match=r"^c.toml: \[operating_range\] velocity_max must be positive"):
        operating_range(robot, {"velocity_max": 0.0}, "c.toml")  # refused before a spec holds it
    for index in range(60):
        designed(spec, 1.0 + index)
    assert len(runspec._DESIGNS) == 64 and len(designs) == 64
    designed(spec, 1e-3)  # still cached
    assert len(designs) == 64
    designed(spec, 100.0)  # the 65th design: the cache starts afresh with it alone
    assert list(runspec._DESIGNS.values()) == [{"k": np.array([100.0])}]
    designed(spec, 1e-3)
    assert len(designs) == 66
