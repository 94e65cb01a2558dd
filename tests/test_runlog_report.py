"""Reading logs back: exact arrays, the summary recomputed from the log alone, truncated logs, tables, plots."""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import Writer as McapWriter

from fdo_pin.cli import main
from fdo_pin.errors import FdoPinError
from fdo_pin.experiment import run
from fdo_pin.model.robot import load_robot
from fdo_pin.output import plain
from fdo_pin.runlog import open_run_log
from fdo_pin.runlog.cdr import JOINT_STATE_SCHEMA, encode_joint_states
from fdo_pin.runlog.cdr_decode import decode_float64_arrays, decode_joint_states
from fdo_pin.runlog.commands import add_log_arguments, run_log_for
from fdo_pin.runlog.figures import LOG_SCALE_SPAN, spans_decades
from fdo_pin.runlog.reader import TRUNCATED, read_run_log
from fdo_pin.sim.scenarios import make_scenario

SUMMARY_KEYS = ("robot", "controller", "scenario", "dt", "duration", "joints", "rms", "max_abs_error_after_1s",
                "max_abs_error_steady", "torque_hf_rms", "torque_total_variation", "disturbance_estimation_rms",
                "disturbance_rms", "saturated_fraction", "parameters", "fdo_pin_version")


def cli(argv: list[str]) -> int:
    """``fdo-pin ...`` exactly as the console script runs it."""
    return main(argv)


@pytest.fixture(scope="module")
def robot():
    return load_robot("paper_2dof")


@pytest.fixture(scope="module")
def runs(robot, tmp_path_factory):
    """Two 2 s paper-arm runs, with and without an observer: controller -> (outcome, MCAP path)."""
    scenario = dataclasses.replace(make_scenario(robot, "paper"), duration=2.0)
    folder = tmp_path_factory.mktemp("logs")
    logged = {}
    for controller in ("fdo-ntsmc", "pd"):
        with open_run_log(folder, robot.name, controller, rrd=False) as log:
            logged[controller] = run(robot, controller, scenario, sinks=log.sinks), log.mcap_path
    return logged


def assert_same_summary(from_log: dict, printed: dict) -> None:
    """Every ``sim --json`` field equal; numbers to 1e-12 relative (RMS errors are ~1e-7 rad: no absolute floor)."""
    for key in SUMMARY_KEYS:
        logged, simulated = from_log[key], printed[key]
        if isinstance(simulated, list) and simulated and isinstance(simulated[0], float):
            assert len(logged) == len(simulated), key
            assert all(math.isclose(a, b, rel_tol=1e-12, abs_tol=0) for a, b in zip(logged, simulated)), key
        elif isinstance(simulated, float):
            assert math.isclose(logged, simulated, rel_tol=1e-12, abs_tol=0), key
        else:
            assert logged == simulated, key


@pytest.mark.parametrize("controller", ["fdo-ntsmc", "pd"])
def test_report_recomputes_the_printed_summary(runs, controller, capsys):
    outcome, path = runs[controller]
    assert cli(["report", str(path), "--json"]) == 0
    [summary] = json.loads(capsys.readouterr().out)  # a list, also for one log
    assert_same_summary(summary, plain(outcome.summary))
    assert (summary["disturbance_estimation_rms"] is None) == (controller == "pd")
    assert summary["status"] == "complete" and summary["truncated"] is False
    assert summary["recovered_until_s"] == pytest.approx(2.0)
    assert summary["log"] == {"mcap": str(path), "rrd": None}


@pytest.mark.parametrize("controller", ["fdo-ntsmc", "pd"])
def test_reader_returns_the_simulated_signals_exactly(runs, controller):
    outcome, path = runs[controller]
    record = read_run_log(path)
    assert sorted(record.signals) == sorted(outcome.record.signals)
    for name in outcome.record.signals:
        assert np.array_equal(record.signals[name], outcome.record.signals[name], equal_nan=True), name
    assert np.allclose(record.t, outcome.record.t, rtol=0, atol=1e-12)
    declared = {"fdo-ntsmc": ["s", "omega", "weight_norm", "tau_command"], "pd": ["tau_command"]}[controller]
    assert sorted(record.signals) == sorted(["q", "v", "q_ref", "v_ref", "a_ref", "tau", "td", *declared])


def test_several_logs_compare_in_one_table(runs, capsys):
    paths = [str(runs[c][1]) for c in ("fdo-ntsmc", "pd")]
    assert cli(["report", *paths]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert all(Path(p).name in lines[0] for p in paths)
    assert lines[2].split()[1:] == ["fdo-ntsmc", "pd"]
    estimation = next(line for line in lines if line.startswith("disturbance_estimation_rms (rad/s²) joint1"))
    assert estimation.split()[-1] == "-" and float(estimation.split()[-2]) > 0
    assert cli(["report", *paths, "--json"]) == 0
    assert [s["controller"] for s in json.loads(capsys.readouterr().out)] == ["fdo-ntsmc", "pd"]


def chunk_offsets(path: Path) -> list[int]:
    with open(path, "rb") as stream:
        return [index.chunk_start_offset for index in make_reader(stream).get_summary().chunk_indexes]


def cut(path: Path, size: int, folder: Path) -> Path:
    copy = folder / f"cut_{size}.mcap"
    copy.write_bytes(path.read_bytes()[:size])
    return copy


def test_a_log_cut_inside_a_chunk_yields_the_chunks_before(runs, tmp_path, capsys):
    outcome, path = runs["fdo-ntsmc"]
    offsets = chunk_offsets(path)
    # chunk 0: the latched topics; chunks 1-5 whole (5 × 250 samples), chunk 6 cut
    truncated = cut(path, offsets[6] + 200, tmp_path)
    record = read_run_log(truncated)
    assert record.truncated and record.status == TRUNCATED
    assert record.t.size == 1250 and record.recovered_until_s == pytest.approx(1.249)
    for name in outcome.record.signals:
        assert np.array_equal(record.signals[name], outcome.record.signals[name][:1250], equal_nan=True)
    assert cli(["report", str(truncated), "--json"]) == 1  # the log records a run that did not complete
    captured = capsys.readouterr()
    [summary] = json.loads(captured.out)
    assert summary["truncated"] is True and summary["recovered_until_s"] == pytest.approx(1.249)
    assert "truncated" in captured.err and captured.err.count("\n") == 1


def test_a_damaged_chunk_is_skipped_naming_the_lost_span_and_the_rest_is_kept(runs, tmp_path, capsys):
    outcome, path = runs["fdo-ntsmc"]
    offsets = chunk_offsets(path)
    data = bytearray(path.read_bytes())
    data[offsets[3] + 120] ^= 0xFF  # inside chunk 3's compressed records (samples 500-749)
    damaged = tmp_path / "damaged.mcap"
    damaged.write_bytes(bytes(data))
    record = read_run_log(damaged)
    assert record.notes == (f"{damaged}: 1 damaged chunk(s) or record(s) skipped; samples lost: t = 0.500 to "
                            "0.749 s; the rest is kept",)
    kept = np.r_[0:500, 750:2001]
    assert not record.truncated and record.status == "complete" and record.lost_spans_s == ((0.5, 0.749),)
    assert np.array_equal(record.signals["q"], outcome.record.signals["q"][kept])
    assert cli(["report", str(damaged), "--json"]) == 1  # the log no longer holds the whole run
    captured = capsys.readouterr()
    assert json.loads(captured.out)[0]["lost_spans_s"] == [[0.5, 0.749]]
    assert captured.err.count("\n") == 1 and "t = 0.500 to 0.749 s" in captured.err


def test_logs_too_short_or_not_logs_are_refused_in_one_line(runs, tmp_path, capsys):
    _, path = runs["fdo-ntsmc"]
    offsets = chunk_offsets(path)
    cases = {
        cut(path, offsets[0] + 10, tmp_path): "before its first complete chunk",
        cut(path, offsets[1] + 10, tmp_path): "before its first complete chunk",  # the latched chunk only
        cut(path, 20, tmp_path): "not a readable MCAP",
        tmp_path / "missing.mcap": "no such file",
    }
    (tmp_path / "notes.mcap").write_text("hello")
    cases[tmp_path / "notes.mcap"] = "not a readable MCAP"
    for log, problem in cases.items():
        assert cli(["report", str(log)]) == 2
        error = capsys.readouterr().err
        assert error.count("\n") == 1 and problem in error and str(log) in error


def test_a_log_with_its_signals_as_jointstates_under_controller_is_refused_in_one_line(runs, tmp_path, capsys):
    """The earlier layout (each signal a JointState on /controller/<name>): one line, exit 2, nothing read."""
    _, path = runs["fdo-ntsmc"]
    earlier = tmp_path / "earlier.mcap"
    with open(path, "rb") as source, open(earlier, "wb") as target:
        reader = make_reader(source)
        writer = McapWriter(target)
        writer.start(profile="ros2")
        for record in reader.iter_metadata():
            writer.add_metadata(record.name, record.metadata)
        channels = {}
        for schema, channel, message in reader.iter_messages():
            if channel.id not in channels:
                moved = channel.topic.startswith("/fdo_pin/")
                name, text = ("sensor_msgs/msg/JointState", JOINT_STATE_SCHEMA) if moved else (schema.name, schema.data)
                topic = "/controller/" + channel.topic.rsplit("/", 1)[1] if moved else channel.topic
                channels[channel.id] = (writer.register_channel(topic, "cdr", writer.register_schema(
                    name, "ros2msg", text if isinstance(text, bytes) else text.encode())), moved)
            data = message.data
            if channels[channel.id][1]:
                [data] = encode_joint_states([message.log_time], ["joint1", "joint2"],
                                             decode_float64_arrays([data], "").values, None, None)
            writer.add_message(channels[channel.id][0], message.log_time, data, message.publish_time)
        writer.finish()
    assert cli(["report", str(earlier)]) == 2
    error = capsys.readouterr().err
    assert error.count("\n") == 1 and str(earlier) in error
    assert "JointState topics under /controller/" in error and "/fdo_pin/fdo_ntsmc/" in error


def test_a_log_cut_before_1_s_is_reported_with_the_figures_it_has(runs, tmp_path, capsys):
    outcome, path = runs["fdo-ntsmc"]
    truncated = cut(path, chunk_offsets(path)[2], tmp_path)  # the first 250 samples: t = 0 to 0.249 s
    assert cli(["report", str(truncated), "--json"]) == 1  # reported as truncated, not refused
    captured = capsys.readouterr()
    [summary] = json.loads(captured.out)
    assert summary["truncated"] is True and summary["status"] == TRUNCATED
    assert summary["recovered_until_s"] == pytest.approx(0.249)
    for key in ("rms", "max_abs_error_after_1s", "max_abs_error_steady", "torque_hf_rms",
                "disturbance_estimation_rms", "disturbance_rms"):
        assert summary[key] == [None, None], key  # the figures from 1 s on: no sample there
    assert summary["torque_total_variation"] == [0.0, 0.0]
    assert summary["saturated_fraction"] == float(np.mean(np.any(
        np.abs(outcome.record.signals["tau_command"][:250]) > 100.0, axis=1)))
    assert captured.err == f"fdo-pin: {truncated}: truncated log (no end record); what is read ends at t = 0.249 s\n"


KILLED_RUN = """
import dataclasses, sys, threading
from pathlib import Path
from fdo_pin.experiment import run
from fdo_pin.output import plain
from fdo_pin.model.robot import load_robot
from fdo_pin.runlog import open_run_log
from fdo_pin.sim.scenarios import make_scenario
robot = load_robot("paper_2dof")
scenario = dataclasses.replace(make_scenario(robot, "paper"), duration=120.0)
log = open_run_log(Path(sys.argv[1]), robot.name, "fdo-ntsmc")
print(log.mcap_path, flush=True)


class Gate:  # after the samples to 5 s have reached the log, the run waits until it is killed: it never ends
    def begin(self, info):
        pass

    def write(self, t, samples):
        if t[-1] >= 5.0:
            threading.Event().wait()

    def end(self, status):
        pass


run(robot, "fdo-ntsmc", scenario, sinks=[*log.sinks, Gate()], plant="pinocchio")
"""


def test_a_run_killed_with_sigkill_leaves_a_readable_log(tmp_path, capsys):
    script = tmp_path / "long_run.py"
    script.write_text(KILLED_RUN)
    process = subprocess.Popen([sys.executable, str(script), str(tmp_path / "logs")], stdout=subprocess.PIPE, text=True)
    try:
        path = Path(process.stdout.readline().strip())
        deadline = time.monotonic() + 600  # only against a hang: the run waits at its gate until killed
        recovered = 0.0
        while recovered < 2.5 and time.monotonic() < deadline and process.poll() is None:
            time.sleep(0.2)
            try:
                recovered = read_run_log(path).recovered_until_s
            except FdoPinError:  # no complete chunk yet
                pass
    finally:
        process.kill()  # SIGKILL: no finally, no end record, no footer
        process.wait()
    assert process.returncode == -9 and recovered >= 2.5  # past the RMS window start (2 s)
    assert cli(["report", str(path), "--json"]) == 1
    captured = capsys.readouterr()
    [summary] = json.loads(captured.out)
    assert summary["truncated"] is True and summary["status"] == TRUNCATED
    assert 2.5 <= summary["recovered_until_s"] < 120
    assert all(value > 0 for value in summary["rms"])
    assert f"{path}: truncated log" in captured.err


def test_png_writes_the_four_figures_and_never_overwrites(runs, tmp_path, capsys):
    paths = [str(runs[c][1]) for c in ("fdo-ntsmc", "pd")]
    figures = tmp_path / "figures"
    assert cli(["report", *paths, "--png", str(figures)]) == 0
    names = sorted(p.name for p in figures.iterdir())
    assert names == ["disturbance.png", "error.png", "torque.png", "tracking.png"]
    contents = {name: (figures / name).read_bytes() for name in names}
    assert all(data.startswith(b"\x89PNG") and len(data) > 10_000 for data in contents.values())
    capsys.readouterr()
    assert cli(["report", *paths, "--png", str(figures)]) == 2
    assert "already holds" in capsys.readouterr().err
    assert {name: (figures / name).read_bytes() for name in names} == contents


def test_png_draws_each_robot_on_its_own_axes(runs, tmp_path, capsys):
    robot = load_robot("paper_3joint", lock={"joint3": 0.0})
    scenario = dataclasses.replace(make_scenario(robot, "paper"), duration=1.1)
    with open_run_log(tmp_path / "logs", robot.name, "pd", rrd=False) as log:
        run(robot, "pd", scenario, sinks=log.sinks)
    figures = tmp_path / "figures"
    assert cli(["report", str(runs["pd"][1]), str(log.mcap_path), "--png", str(figures)]) == 0
    capsys.readouterr()
    assert sorted(p.name for p in figures.iterdir()) == ["paper_2dof", "paper_3joint"]
    for folder in figures.iterdir():
        assert sorted(p.name for p in folder.iterdir()) == ["disturbance.png", "error.png", "torque.png", "tracking.png"]


def test_error_plots_turn_logarithmic_when_errors_span_decades(runs):
    records = {name: read_run_log(path) for name, (_, path) in runs.items()}  # the panels from 1 s on
    e = {name: (r.signals["q"] - r.signals["q_ref"])[r.t >= 1.0, 0] for name, r in records.items()}
    rms = {name: float(np.sqrt(np.mean(values**2))) for name, values in e.items()}
    assert rms["pd"] > LOG_SCALE_SPAN * rms["fdo-ntsmc"]  # PD against FDO-NTSMC on the paper arm
    assert spans_decades([e["fdo-ntsmc"], e["pd"]])
    assert not spans_decades([e["pd"], 3 * e["pd"]]) and not spans_decades([e["pd"]])


def test_png_without_matplotlib_is_one_line(runs, tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "matplotlib", None)  # import matplotlib -> ImportError
    assert cli(["report", str(runs["pd"][1]), "--png", str(tmp_path / "figures")]) == 2
    error = capsys.readouterr().err
    assert error.count("\n") == 1 and "needs matplotlib" in error and "fdo-pin[plot]" in error
    assert not (tmp_path / "figures").exists()


def test_log_options_of_a_run_command(tmp_path):
    parser = argparse.ArgumentParser()
    add_log_arguments(parser)
    assert parser.parse_args([]).log_dir == Path("logs")
    quiet = run_log_for(parser.parse_args(["--no-log", "--log-dir", str(tmp_path)]), "paper_2dof", "pd")
    assert quiet.sinks == [] and quiet.paths() is None and list(tmp_path.iterdir()) == []
    logged = run_log_for(parser.parse_args(["--log-dir", str(tmp_path / "runs")]), "paper_2dof", "pd")
    assert logged.mcap_path.parent == tmp_path / "runs" and logged.rrd_path.exists() and len(logged.guard.writers) == 2


SPECIAL = np.array([np.nan, -np.nan, np.inf, -np.inf, -0.0, 5e-324, -1.7976931348623157e308, np.pi])


def bits(values) -> np.ndarray:
    return np.asarray(values, dtype=np.float64).view(np.uint64)


def test_cdr_decoding_is_bit_exact():
    rng = np.random.default_rng(3)
    stamps = np.array([0, 1, 999_999_999, 12 * 10**9 + 5, -1_700_000_000, 10**13], dtype=np.int64)
    position, velocity, effort = rng.normal(size=(3, stamps.size, 4))
    position.reshape(-1)[: SPECIAL.size] = SPECIAL
    names = ["a", "bb", "ccc", "dddd"]
    states = decode_joint_states(encode_joint_states(stamps, names, position, velocity, effort), "t")
    assert states.names == names and np.array_equal(states.stamps_ns, stamps)
    for decoded, original in ((states.position, position), (states.velocity, velocity), (states.effort, effort)):
        assert np.array_equal(bits(decoded), bits(original))
    empty = decode_joint_states(encode_joint_states(stamps, names, position, velocity, None), "t")
    assert empty.effort.shape == (stamps.size, 0)


def test_cdr_decoding_refuses_mixed_layouts():
    stamps = np.zeros(1, dtype=np.int64)
    one = encode_joint_states(stamps, ["a", "b"], np.zeros((1, 2)), None, None)
    renamed = encode_joint_states(stamps, ["a", "c"], np.zeros((1, 2)), None, None)
    longer = encode_joint_states(stamps, ["a", "bbbbbbbb"], np.zeros((1, 2)), None, None)
    with pytest.raises(FdoPinError, match="names or labels change"):
        decode_joint_states(one + renamed, "topic")
    with pytest.raises(FdoPinError, match="length"):
        decode_joint_states(one + longer, "topic")
    with pytest.raises(FdoPinError, match="not little-endian CDR"):
        decode_joint_states([b"\x00\x00\x00\x00" + one[0][4:]], "topic")


def test_a_report_of_many_logs_wraps_to_the_terminal_in_blocks_that_keep_every_cell():
    from fdo_pin.runlog.report import comparison_table

    joints = ["shoulder", "elbow"]
    summaries = [{"robot": "arm", "controller": f"c{k}", "scenario": "paper", "plant": "native", "status": "complete",
                  "recovered_until_s": 2.0, "joints": joints, "saturated_fraction": 0.0,
                  **{key: [0.001 * (k + 1), 0.002] for key in ("rms", "max_abs_error_after_1s", "max_abs_error_steady",
                                                               "torque_hf_rms", "torque_total_variation",
                                                               "disturbance_estimation_rms", "disturbance_rms")}}
                 for k in range(14)]
    labels = [f"20261221T120000Z_arm_controller_{k:02d}.mcap" for k in range(14)]
    whole = comparison_table(summaries, labels)
    wrapped = comparison_table(summaries, labels, width=120)
    assert max(map(len, whole.splitlines())) > 600  # 14 logs side by side
    assert max(map(len, wrapped.splitlines())) <= 120
    blocks = wrapped.split("\n\n")
    assert len(blocks) > 1 and all(len(b.splitlines()) == len(whole.splitlines()) for b in blocks)
    cells = lambda text: sorted(cell for line in text.splitlines() for cell in line.split("  ")[1:] if cell.strip())  # noqa: E731
    assert sorted(c.strip() for c in cells(wrapped)) == sorted(c.strip() for c in cells(whole))
    assert [line.split("  ")[0] for line in blocks[-1].splitlines()] == [line.split("  ")[0] for line in whole.splitlines()]
