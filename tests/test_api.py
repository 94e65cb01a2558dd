"""The public API (``fdo_pin.__all__``, loaded lazily) and the examples/ folder a newcomer starts from."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
from conftest import needs_c_compiler

import fdo_pin
from fdo_pin.cli import main
from fdo_pin.config import load_config
from fdo_pin.control.design import command_delay, design_point
from fdo_pin.model.robot import load_robot
from fdo_pin.tomlfile import tomllib  # tomli before Python 3.11

ROOT = Path(__file__).resolve().parent.parent
EXAMPLES = ROOT / "examples"


def test_import_fdo_pin_alone_imports_neither_casadi_nor_pinocchio():
    probe = ("import sys, fdo_pin; print(json.dumps(sorted(m for m in ('casadi', 'pinocchio', 'numpy') "
             "if m in sys.modules)))")
    out = subprocess.run([sys.executable, "-c", f"import json; {probe}"], capture_output=True, text=True, check=True)
    assert json.loads(out.stdout) == []
    used = subprocess.run([sys.executable, "-c", "import sys, fdo_pin; fdo_pin.load_robot; "
                           "print('pinocchio' in sys.modules)"], capture_output=True, text=True, check=True)
    assert used.stdout.strip() == "True"  # the name, once used, brings its module


def test_every_public_name_resolves_to_the_documented_object():
    from fdo_pin.experiment import run
    from fdo_pin.model.hardware import Hardware

    assert fdo_pin.run is run and fdo_pin.Hardware is Hardware and fdo_pin.load_robot is load_robot
    summary = fdo_pin.__doc__
    for name in fdo_pin.__all__:
        value = getattr(fdo_pin, name)
        assert value is not None and name in dir(fdo_pin)
        if name != "__version__":
            assert value.__doc__ and value.__module__.startswith("fdo_pin."), name
            assert f"\n{name}(" in summary or f" {name}" in summary, name  # listed in the module docstring
    try:
        fdo_pin.no_such_name
    except AttributeError as error:
        assert "no_such_name" in str(error)
    else:
        raise AssertionError("an unknown name resolved")


@needs_c_compiler
def test_the_quickstart_runs_end_to_end():
    out = subprocess.run([sys.executable, str(EXAMPLES / "quickstart.py")], capture_output=True, text=True,
                         cwd=ROOT, timeout=600)
    assert out.returncode == 0, out.stderr
    lines = {line.split(" =")[0]: line for line in out.stdout.splitlines() if " = " in line}
    # M(q) of the paper's arm at q = (0.1, -0.2), by hand from docs/method.md §1 (J1 = J2 = 5 kg·m²)
    l1, l2, m1, m2, c2 = 1.0, 0.8, 0.5, 1.5, math.cos(-0.2)
    m11 = (m1 + m2) * l1**2 + m2 * l2**2 + 2 * m2 * l1 * l2 * c2 + 5
    m12, m22 = m2 * l2**2 + m2 * l1 * l2 * c2, m2 * l2**2 + 5
    printed = json.loads(lines["M(q)"].split("=")[1].split("kg")[0])
    assert np.allclose(printed, [[m11, m12], [m12, m22]], rtol=0, atol=1e-6)
    tau = json.loads(lines["one step: tau"].split("=")[1].split("N m")[0])
    assert lines["one step: tau"].endswith("status 0") and all(abs(t) <= 100 for t in tau)  # D19's limit
    rms = json.loads(lines["rms"].split("=")[1].split("rad")[0])
    worst = json.loads(lines["max |e| after 1 s"].split("=")[1].split("rad")[0])
    assert len(rms) == 2 and all(0 < r <= w < 5e-3 for r, w in zip(rms, worst))  # check's 5 mrad at 1 ms


def test_the_example_gains_load_through_the_cli_and_reach_the_controller(tmp_path, capsys):
    path = EXAMPLES / "gains.toml"
    written = tomllib.loads(path.read_text())
    config = load_config(path)
    robot = fdo_pin.load_robot("paper_2dof")
    controller = fdo_pin.build_controller(robot, "fdo-ntsmc")
    values = fdo_pin.controller_values(robot, controller, 1e-3, config.controller, path)
    assert values["phi"].tolist() == [written["controller"]["phi"]] * 2  # over the designed phi
    assert values["epsilon"].tolist() == [written["controller"]["fdo-ntsmc"]["epsilon"]] * 2
    pd = fdo_pin.build_controller(robot, "pd")  # a shared key a controller does not have is left alone
    assert "phi" not in fdo_pin.controller_values(robot, pd, 1e-3, config.controller, path)
    status = main(["sim", "--config", str(path), "--duration", "0.2", "--no-log", "--json", "--plant", "pinocchio",
                   "--backend", "casadi"])
    document = json.loads(capsys.readouterr().out)
    assert status == 0 and document["parameters"]["k"] == [written["controller"]["fdo-ntsmc"]["k"]] * 2


def test_the_example_drive_loads_through_the_cli_and_sizes_the_observer():
    path = EXAMPLES / "drive.toml"
    written = tomllib.loads(path.read_text())["hardware"]
    robot = load_robot("ur5")
    hardware = load_config(path).hardware_for(robot)
    assert {key: getattr(hardware, key) for key in written} == written and not hardware.ideal
    # by hand (docs/method.md §7): T = h/2 + latency + h/2 (difference over one sample) = 1.25 ms,
    # T_o = T + 1/(2π·500 Hz) + 1/(2π·1 kHz) = 1.727 ms; d = round((T_o − h/2)/h) = 1; h_o = max(h, T_o/2) = h
    h = 1e-3
    effect = h / 2 + written["latency_s"] + h / 2 + 1 / (2 * math.pi * written["velocity_filter_hz"]) \
        + 1 / (2 * math.pi * written["actuator_bandwidth_hz"])
    assert round((effect - h / 2) / h) == 1 == command_delay(robot, h, hardware)
    assert design_point(robot, h, hardware=hardware).observer_period == h
