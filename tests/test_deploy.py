"""`fdo-pin codegen`: a folder that builds with make, whose closed loop matches Python's RMS."""

from __future__ import annotations

import subprocess
from pathlib import Path

import numpy as np
import pytest

from fdo_pin.cli import main
from fdo_pin.experiment import run
from fdo_pin.robot import load_robot
from fdo_pin.scenarios import make_scenario

from conftest import PAPER_URDF


def test_codegen_make_and_closed_loop_rms_matches_python(tmp_path, capfd):
    out = tmp_path / "out"
    assert main(["codegen", str(PAPER_URDF), "-o", str(out)]) == 0
    capfd.readouterr()
    names = {p.name for p in out.iterdir()}
    assert {"Makefile", "CMakeLists.txt", "closed_loop.c", "closed_loop_config.h", "paper_2dof_dynamics.c",
            "paper_2dof_dynamics.h", "paper_2dof_fdo_ntsmc.c", "paper_2dof_fdo_ntsmc_step.h"} <= names
    subprocess.run(["make", "-C", str(out)], check=True, capture_output=True)
    printed = subprocess.run([str(out / "closed_loop")], check=True, capture_output=True, text=True).stdout
    line = next(line for line in printed.splitlines() if line.startswith("rms:"))
    c_rms = np.array([float(x) for x in line.split()[1:]])
    robot = load_robot(PAPER_URDF)
    python_rms = np.array(run(robot, "fdo-ntsmc", make_scenario(robot, "paper")).summary["rms"])
    assert np.allclose(c_rms, python_rms, rtol=0, atol=1e-9), (c_rms, python_rms)
    header = (out / "paper_2dof_fdo_ntsmc_step.h").read_text()
    assert "#define PAPER_2DOF_FDO_NTSMC_PARAM_EPSILON" in header and "PAPER_2DOF_FDO_NTSMC_DEFAULT_PARAMS {" in header


def test_several_controllers_and_cmake_build(tmp_path, capfd):
    out = tmp_path / "ur5"
    assert main(["codegen", "ur5", "-o", str(out), "--controller", "fdo-ntsmc", "--controller", "ndo-ntsmc"]) == 0
    capfd.readouterr()
    assert (out / "ur5_ndo_ntsmc_step.h").is_file()
    build = tmp_path / "build"
    subprocess.run(["cmake", "-S", str(out), "-B", str(build)], check=True, capture_output=True)
    subprocess.run(["cmake", "--build", str(build)], check=True, capture_output=True)
    assert (build / "closed_loop").is_file()


@pytest.mark.parametrize("case", ["file_in_the_way", "not_empty", "parent_is_a_file", "not_writable", "bad_target"])
def test_bad_output_or_target_is_one_line_status_2_and_writes_nothing(tmp_path, capfd, case):
    out = tmp_path / "out"
    target = str(PAPER_URDF)
    if case == "file_in_the_way":
        out.write_text("precious")
    elif case == "not_empty":
        out.mkdir()
        (out / "keep.txt").write_text("precious")
    elif case == "parent_is_a_file":
        (tmp_path / "plain.txt").write_text("x")
        out = tmp_path / "plain.txt" / "out"
    elif case == "not_writable":
        out = Path("/proc") / "fdo-pin-out"  # even root cannot create folders here
    else:
        target = str(tmp_path / "missing.urdf")
    status = main(["codegen", target, "-o", str(out)])
    _, err = capfd.readouterr()
    assert status == 2 and len(err.strip().splitlines()) == 1 and err.startswith("fdo-pin: ")
    if case == "file_in_the_way":
        assert out.read_text() == "precious"
    if case == "not_empty":
        assert sorted(p.name for p in out.iterdir()) == ["keep.txt"]


def test_force_writes_into_a_non_empty_folder(tmp_path, capfd):
    out = tmp_path / "out"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    assert main(["codegen", str(PAPER_URDF), "-o", str(out), "--force"]) == 0
    capfd.readouterr()
    assert (out / "keep.txt").read_text() == "mine" and (out / "Makefile").is_file()
