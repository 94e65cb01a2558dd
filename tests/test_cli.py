"""The command line: `robots`, `info`, and one-line refusals with exit status 2."""

from __future__ import annotations

import subprocess
import sys
import xml.etree.ElementTree as ElementTree

import numpy as np
import pytest
from conftest import (
    PAPER_URDF,
    joint,
    link,
    needs_c_compiler,
    robot_xml,
    unlimited_paper_arm,
)
from test_output import strict_loads

from fdo_pin import __version__
from fdo_pin.campaigns import paper
from fdo_pin.cli import main
from fdo_pin.control.controllers import build_controller
from fdo_pin.control.gains import controller_values
from fdo_pin.model.catalog import CATALOG, example_robot_data_dir
from fdo_pin.model.robot import load_robot

BAXTER = example_robot_data_dir() / "baxter_description" / "urdf" / "baxter.urdf"


def run_cli(capfd, *args: str) -> tuple[int, str, str]:
    status = main(list(args))
    out, err = capfd.readouterr()
    return status, out, err


def test_info_describes_the_paper_arm(capfd):
    status, out, _ = run_cli(capfd, "info", str(PAPER_URDF))
    assert status == 0
    assert "nq = 2 (Pinocchio), nv = 2" in out
    assert "joint1" in out and "joint2" in out and "CasADi SX instructions: M" in out
    row = next(line for line in out.splitlines() if line.startswith("joint2"))
    assert row.split()[1:7] == ["revolute", "-3.14159", "3.14159", "10", "100", "5"]


def test_info_describes_ur5_and_kinova_continuous_joints(capfd):
    status, out, _ = run_cli(capfd, "info", "ur5")
    assert status == 0 and "shoulder_pan_joint" in out and "nv = 6" in out
    status, out, _ = run_cli(capfd, "info", "kinova")
    assert status == 0 and "nq = 9 (Pinocchio), nv = 6" in out and "continuous" in out


def test_robots_lists_names_with_dof(capfd):
    status, out, _ = run_cli(capfd, "robots")
    assert status == 0
    rows = {line.split()[0]: line.split()[1] for line in out.splitlines()[1:]}
    assert rows["panda"] == "7" and rows["ur5"] == "6" and rows["double_pendulum_continuous"] == "2"


@pytest.mark.filterwarnings("ignore::fdo_pin.errors.FdoPinWarning")  # notes about the URDFs belong to `info`
def test_catalog_dof_is_the_loaded_models():
    # `robots` lists each entry's declared dof without loading it: Pinocchio's model is the oracle
    declared = {name: entry.dof for name, entry in CATALOG.items()}
    assert declared == {name: load_robot(name).dof for name in CATALOG}


HEAVY_MODULES = ("casadi", "pinocchio", "rerun", "distributed", "dask", "mcap", "numpy")


@pytest.mark.parametrize("command", [["--version"], ["--help"], ["robots"], ["robots", "--json"], ["sweep", "--help"]])
def test_light_commands_import_no_heavy_library(command):
    # a fresh interpreter: which modules importing the CLI and running the command leaves loaded
    code = ("import contextlib, io, sys\n"
            "from fdo_pin.cli import main\n"
            "with contextlib.redirect_stdout(io.StringIO()), contextlib.suppress(SystemExit):\n"
            f"    status = main({command!r})\n"
            f"print(sorted(name for name in sys.modules if name.split('.')[0] in {HEAVY_MODULES!r}))\n")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert result.stdout.strip() == "[]", result.stdout


def _bad_inputs(tmp_path):
    malformed = tmp_path / "malformed.urdf"
    malformed.write_text("<robot><link name='a'></robot>")
    empty = tmp_path / "empty.urdf"
    empty.write_text("")
    floating = tmp_path / "floating.urdf"
    floating.write_text(robot_xml(joint("a", "base", "l1", kind="floating"), link("l1")))
    negative = tmp_path / "negative.urdf"
    negative.write_text(robot_xml(joint("a", "base", "l1"), link("l1", mass="-2")))
    armature = tmp_path / "armature.urdf"
    armature.write_text(robot_xml(joint("a", "base", "l1"), link("l1")))
    armature.with_suffix(".toml").write_text("[joints]\narmature = [1, 2]\n")
    dangling = tmp_path / "dangling.urdf"  # urdfdom prints its own error to stderr for this one
    dangling.write_text(robot_xml(joint("a", "base", "nolink")))
    return [
        (["info", str(dangling)], "child link [nolink] of joint [a] not found"),
        (["info", str(tmp_path / "missing.urdf")], "no such file"),
        (["info", str(tmp_path)], "is a directory"),
        (["info", str(empty)], "empty file"),
        (["info", str(example_robot_data_dir() / "ur_description/urdf/ur3.urdf")], "no <link>"),
        (["info", str(malformed)], "malformed XML"),
        (["info", str(floating)], "floating"),
        (["info", str(negative)], "negative mass"),
        (["info", str(armature)], "armature has 2 values"),
        (["info", "no_such_robot"], "unknown robot name"),
        (["info", "ur5", "--lock", "no_such_joint=0.1"], "cannot lock joint 'no_such_joint'"),
    ]


def test_bad_inputs_get_one_line_and_status_2_with_urdfdom_noise_kept_off_screen(tmp_path, capfd):
    for args, message in _bad_inputs(tmp_path):
        status, out, err = run_cli(capfd, *args)
        assert status == 2, args
        assert message in err, (args, err)
        assert len(err.strip().splitlines()) == 1, (args, err)  # no urdfdom noise, no traceback
        assert err.startswith("fdo-pin: ")
        assert out == ""


def test_installed_console_script_refuses_bad_input_without_traceback(tmp_path):
    missing = tmp_path / "missing.urdf"
    result = subprocess.run(
        [sys.executable, "-m", "fdo_pin.cli", "info", str(missing)], capture_output=True, text=True, check=False
    )
    assert result.returncode == 2
    assert result.stderr.strip() == f"fdo-pin: {missing}: no such file"


def test_sim_json_has_every_field(capfd, tmp_path):
    status, out, _ = run_cli(capfd, "sim", "--json", "--duration", "1.5", "--log-dir", str(tmp_path))
    assert status == 0
    import json

    summary = json.loads(out)
    for key in ("robot", "controller", "scenario", "dt", "duration", "joints", "rms", "max_abs_error_after_1s",
                "max_abs_error_steady", "torque_hf_rms", "torque_total_variation", "disturbance_estimation_rms",
                "saturated_fraction", "parameters", "log"):
        assert key in summary, key
    assert summary["robot"] == "paper_2dof" and summary["controller"] == "fdo-ntsmc" and summary["scenario"] == "paper"
    robot = load_robot("paper_2dof")  # the gains designed for the arm, which its sidecar leaves alone
    designed = controller_values(robot, build_controller(robot, "fdo-ntsmc"), summary["dt"])
    assert len(summary["rms"]) == 2 and summary["parameters"]["epsilon"] == designed["epsilon"].tolist()
    assert summary["log"]["mcap"].endswith(".mcap") and summary["log"]["rrd"].endswith(".rrd")


def test_sim_table_output(capfd):
    status, out, _ = run_cli(capfd, "sim", "--controller", "pd", "--duration", "1.2", "--no-log")
    assert status == 0 and "joint1" in out and "rms rad" in out and "log: none" in out


@pytest.mark.parametrize(
    "args, config, message",
    [
        (["--controller", "lqr"], None, "unknown controller"),
        (["--scenario", "moon"], None, "unknown scenario"),
        (["--duration", "0"], None, "must be a positive number of seconds"),
        (["--duration", "-2"], None, "must be a positive number of seconds"),
        ([], "[controller.fdo-ntsmc]\nexp_p = 4\n", "positive odd integer"),
        ([], "[controller.fdo-ntsmc]\nexp_p = 7\nexp_q = 3\n", "1 < p/q < 2"),
        ([], "[controller]\nk = -1.0\n", "[controller] parameter 'k' is outside its range 0 ≤ k ≤ 4e+12 1/s²: got -1"),
        ([], "[scenario]\ndt = 2\n", "scenario dt = 2 s is above 1 s"),
        ([], "[controller]\nsigma = nan\n", "NaN"),
        ([], "[scenario]\ndt = 0\n", "dt must be positive"),
        ([], "[scenario]\nduration = nan\n", "finite number"),
        (["--duration", "1"], "[scenario]\nduration = -2\n", "run.toml: scenario duration must be positive"),  # not hidden
        ([], "[controller]\nfoo = 1\n", "unknown parameter"),
        ([], "[plant]\nx = 1\n", "unknown section"),
        (["--backend", "gpu"], None, "unknown backend"),
        (["--plant", "moon"], None, "unknown plant"),
    ],
)
def test_sim_bad_input_is_one_line_and_status_2(capfd, tmp_path, args, config, message):
    if config is not None:
        path = tmp_path / "run.toml"
        path.write_text(config)
        args = [*args, "--config", str(path)]
    status, out, err = run_cli(capfd, "sim", "--no-log", *args)
    assert status == 2, err
    assert message in err and len(err.strip().splitlines()) == 1 and out == ""


def test_argparse_errors_are_one_line_too(capfd):
    with pytest.raises(SystemExit) as exited:
        main(["sim", "--duration", "abc"])
    _, err = capfd.readouterr()
    assert exited.value.code == 2 and len(err.strip().splitlines()) == 1 and "invalid float value" in err


def test_a_run_that_stops_says_so_in_one_line_and_status_1(capfd, tmp_path):
    """An arm whose sidecar declares no effort limit, and a PD of 1e9 N·m/rad without damping: the state
    overflows and the run stops."""
    unlimited = unlimited_paper_arm(tmp_path)
    config = tmp_path / "wild.toml"
    config.write_text("[controller.pd]\nkp = 1e9\nkd = 0\n")
    status, _, err = run_cli(capfd, "sim", str(unlimited), "--controller", "pd", "--duration", "2", "--config", str(config),
                             "--log-dir", str(tmp_path / "logs"))
    assert status == 1 and err.startswith("fdo-pin: run stopped: ") and len(err.strip().splitlines()) == 1
    assert len(list((tmp_path / "logs").glob("*.mcap"))) == 1  # the log of the stopped run is kept
    status, out, err = run_cli(capfd, "sim", str(unlimited), "--controller", "pd", "--duration", "2", "--config",
                               str(config), "--log-dir", str(tmp_path / "logs"), "--json")
    document = strict_loads(out)  # --json: still one strict document, saying why and where the log is
    assert status == 1 and err.startswith("fdo-pin: run stopped: ") and len(err.strip().splitlines()) == 1
    assert document["stopped"] == err.strip().removeprefix("fdo-pin: run stopped: ")
    assert document["verdict"] == "stopped"
    assert (document["robot"], document["controller"], document["scenario"]) == ("paper_2dof", "pd", "paper")
    assert document["log"]["mcap"] in {str(p) for p in (tmp_path / "logs").glob("*.mcap")}


def test_refused_gains_create_no_log_folder(capfd, tmp_path):
    """The gains are checked before the log is opened: a refusal leaves nothing, not even the folder."""
    config = tmp_path / "nan.toml"
    config.write_text("[controller]\nk = nan\n")
    status, out, err = run_cli(capfd, "sim", "--config", str(config), "--log-dir", str(tmp_path / "fresh" / "a"))
    assert (status, out) == (2, "") and err == f"fdo-pin: {config}: [controller] parameter 'k' is NaN\n"
    assert not (tmp_path / "fresh").exists()


def test_every_subcommand_prints_strict_json(capfd, tmp_path, monkeypatch):
    documents = {}

    def run_json(name, *args):
        status, out, err = run_cli(capfd, name, *args, "--json")
        assert status == 0, err
        documents[name] = strict_loads(out)  # NaN / Infinity tokens would be refused here
        return documents[name]

    robots = run_json("robots")
    assert {"name": "panda", "dof": 7} .items() <= next(r for r in robots if r["name"] == "panda").items()
    info = run_json("info", "kinova")
    assert info["nq"] == 9 and info["dof"] == 6 and info["joints"][0]["lower"] is None  # continuous: unbounded
    summary = run_json("sim", "--duration", "1.2", "--controller", "pd", "--log-dir", str(tmp_path / "logs"))
    assert summary["disturbance_estimation_rms"] is None and summary["rms"] == [None, None]  # no RMS window yet
    [logged] = run_json("report", summary["log"]["mcap"])
    assert logged["controller"] == "pd" and logged["max_abs_error_after_1s"] == summary["max_abs_error_after_1s"]
    converted = run_json("replay", summary["log"]["mcap"], "--save", str(tmp_path / "copy.rrd"))
    replayed = run_json("openloop", "paper_2dof", summary["log"]["mcap"], "--controller", "pd", "--log-dir",
                        str(tmp_path / "openloop"))
    assert replayed["samples"] == 1201 and replayed["disturbance_estimation_rms"] is None  # pd: no observer
    assert converted == {"mcap": summary["log"]["mcap"], "rrd": str(tmp_path / "copy.rrd")}
    checked = run_json("check", "paper_2dof", "--task", "hold-middle")
    assert checked["robot"] == "paper_2dof" and [t["task"] for t in checked["controllers"][0]["tasks"]] == ["hold-middle"]
    generated = run_json("codegen", "paper_2dof", "-o", str(tmp_path / "out"))
    assert generated["robot"] == "paper_2dof" and str(tmp_path / "out" / "Makefile") in generated["files"]
    monkeypatch.setattr(paper, "section6", lambda run: {"rows": [{"log": summary["log"], "rms": [float("nan")]}]})
    monkeypatch.setattr(paper, "section7", lambda run, hardware=None: {"rows": [{"log": None}]})
    reproduced = run_json("paper", "--no-log")
    assert reproduced["section6"]["rows"][0]["rms"] == [None] and reproduced["logs"] == [summary["log"]]


def test_paper_says_where_its_logs_went(capfd, tmp_path, monkeypatch):
    logs = [{"mcap": str(tmp_path / f"{k}.mcap"), "rrd": str(tmp_path / f"{k}.rrd")} for k in range(3)]
    monkeypatch.setattr(paper, "section6", lambda run: {"rows": [{"log": log} for log in logs[:2]]})
    monkeypatch.setattr(paper, "section7", lambda run, hardware=None: {"rows": [{"log": logs[2] if hardware is None else None}]})
    monkeypatch.setattr(paper, "format_report", lambda result: "the tables")
    status, out, _ = run_cli(capfd, "paper", "--log-dir", str(tmp_path))
    assert status == 0 and out.splitlines() == ["the tables", f"logs: 3 runs, 6 files (.mcap record, .rrd view) in {tmp_path}/"]


@pytest.mark.parametrize("args", [
    ["robots", "--bogus"], ["info", "no_such_robot"], ["sim", "--scenario", "moon"], ["paper", "--backend", "gpu"],
    ["check", "paper_2dof", "--task", "no_such_task"],
    ["codegen", "no_such_robot", "-o", "x"], ["report", "missing.mcap"], ["replay", "missing.mcap", "--json"],
    ["replay", "missing.mcap"], ["openloop", "paper_2dof", "missing.mcap"], ["sweep", "no_such_robot"], ["sweep", "paper_2dof", "--runs", "0"],
    ["tune", "paper_2dof", "-o", "tuned.toml", "--controller", "moon"],
    ["tune", "paper_2dof", "-o", "tuned.toml", "--scenario", "moon"],
])
def test_bad_input_is_status_2_on_every_subcommand(capfd, tmp_path, monkeypatch, args):
    monkeypatch.chdir(tmp_path)
    try:
        status = main(args)
    except SystemExit as exited:  # argparse refuses an unknown option itself
        status = exited.code
    out, err = capfd.readouterr()
    assert status == 2 and out == "" and err.startswith("fdo-pin: ") and len(err.strip().splitlines()) == 1
    assert list(tmp_path.iterdir()) == []  # nothing half-written


def test_version_and_python_dash_m(tmp_path):
    for command in ([sys.executable, "-m", "fdo_pin", "--version"], [sys.executable, "-m", "fdo_pin.cli", "--version"]):
        result = subprocess.run(command, capture_output=True, text=True, cwd=tmp_path, check=False)
        assert result.returncode == 0 and result.stdout.strip() == f"fdo-pin {__version__}"


def test_chain_picks_baxters_left_arm_and_locks_the_rest(capfd):
    status, out, err = run_cli(capfd, "info", str(BAXTER), "--chain", "torso:left_gripper", "--lock", "head_pan=0.5",
                               "--json")
    assert status == 0, err
    info = strict_loads(out)
    assert [j["name"] for j in info["joints"]] == ["left_s0", "left_s1", "left_e0", "left_e1", "left_w0", "left_w1",
                                                   "left_w2"]
    assert info["locked"]["head_pan"] == 0.5 and info["locked"]["right_s1"] == 0.0  # --lock overrides the default
    assert {"l_gripper_l_finger_joint", "l_gripper_r_finger_joint"} <= set(info["locked"])  # the mimic pair too
    robot = load_robot("baxter_left_arm")
    assert robot.chain == ("torso", "left_gripper") and robot.joint_names == tuple(j["name"] for j in info["joints"])
    wrist = ElementTree.parse(BAXTER).getroot().find("link[@name='left_wrist']/inertial/mass")
    assert robot.link_masses["left_w2"] > float(wrist.get("value")) + 0.1  # hand and gripper ride on it as a payload


def test_chain_default_lock_is_zero_clipped_into_the_limits(write_urdf):
    path = write_urdf(robot_xml(joint("a", "base", "l1"), link("l1"),
                                joint("side", "base", "l2", extra="").replace('lower="-1.5"', 'lower="0.2"'), link("l2")))
    robot = load_robot(path, chain=("base", "l1"))
    assert robot.joint_names == ("a",) and robot.locked == {"side": 0.2}


@pytest.mark.parametrize("chain, message", [
    ("torso:no_such_link", "no link 'no_such_link'"),
    ("left_gripper:torso", "link 'torso' is not below link 'left_gripper'"),
    ("right_wrist:left_gripper", "link 'left_gripper' is not below link 'right_wrist'"),
    ("torso", "expected BASE_LINK:TIP_LINK"),
])
def test_bad_chains_are_one_line_and_status_2(capfd, chain, message):
    try:
        status = main(["info", str(BAXTER), "--chain", chain])
    except SystemExit as exited:
        status = exited.code
    out, err = capfd.readouterr()
    assert status == 2 and message in err and len(err.strip().splitlines()) == 1 and out == ""


@pytest.mark.slow
def test_baxter_left_arm_runs_the_stress_scenario(capfd):
    status, out, err = run_cli(capfd, "sim", "baxter_left_arm", "--scenario", "stress", "--duration", "1.2",
                               "--no-log", "--json")
    assert status == 0, err
    summary = strict_loads(out)
    assert summary["robot"] == "baxter_left_arm" and len(summary["joints"]) == 7


@needs_c_compiler
def test_sim_plants_native_and_pinocchio_report_the_same_figures(capfd):
    summaries = {}
    for plant in ("native", "pinocchio"):
        status, out, err = run_cli(capfd, "sim", "--json", "--duration", "1.2", "--no-log", "--plant", plant)
        assert status == 0, err
        summaries[plant] = strict_loads(out)
    assert summaries["native"]["plant"] == "native" and summaries["pinocchio"]["plant"] == "pinocchio"
    assert np.allclose(summaries["native"]["max_abs_error_after_1s"], summaries["pinocchio"]["max_abs_error_after_1s"],
                       rtol=1e-9, atol=0)


def test_sim_without_a_c_compiler_falls_back_to_the_pinocchio_plant_with_a_note(capfd, monkeypatch):
    monkeypatch.setenv("CC", "/nonexistent/cc")
    status, out, err = run_cli(capfd, "sim", "--json", "--duration", "0.2", "--no-log")
    assert status == 0 and strict_loads(out)["plant"] == "pinocchio"
    assert "fdo-pin: no C compiler found; using the pinocchio plant instead" in err.splitlines()


def test_codegen_takes_the_gains_of_a_config(capfd, tmp_path):
    config = tmp_path / "gains.toml"
    config.write_text("[controller.fdo-ntsmc]\nk = [123.25, 456.75]\n")
    status, _, err = run_cli(capfd, "codegen", "paper_2dof", "-o", str(tmp_path / "out"), "--config", str(config))
    assert status == 0, err
    defaults = next(line for line in (tmp_path / "out" / "paper_2dof_fdo_ntsmc_step.h").read_text().splitlines()
                    if "DEFAULT_PARAMS" in line and "{" in line)
    assert "123.25, 456.75" in defaults
    config.write_text("[scenario]\nduration = 2.0\n")
    status, _, err = run_cli(capfd, "codegen", "paper_2dof", "-o", str(tmp_path / "other"), "--config", str(config))
    assert status == 2 and "[scenario] settings do not apply to codegen" in err
