"""A new controller is one law and one registry line: its parameters and signals reach `sim`, the
MCAP, the rrd, `report` and the generated C header with no other edit."""

from __future__ import annotations

import json

import casadi as ca
import numpy as np
import pytest
from conftest import needs_c_compiler
from test_runlog_mcap import decoded
from test_runlog_rerun import chunks_by_entity, temporal_column

from fdo_pin.cli import main
from fdo_pin.control.controllers import REGISTRY, ControllerSpec, Law, LawTorque
from fdo_pin.control.parameters import Parameter
from fdo_pin.runlog import read_run_log
from fdo_pin.signals import Signal

pytestmark = needs_c_compiler

SQUARED_ERROR = Signal("squared_error", "rad²", "the squared tracking error e²", "e²", "squared_error")


class SquaredErrorPD(Law):
    """``τ = M0 (q̈_d − k e − 2√k ė) + C0 q̇ + G0`` (k in s⁻²), publishing e² per joint."""

    diagnostics = (SQUARED_ERROR,)

    def parameters(self, dof: int) -> tuple[Parameter, ...]:
        return (Parameter("squared_error_stiffness", "1/s²", "k of the tiny law", per_joint=True, bounds=(0.0, 1e8)),)

    def default_values(self, design) -> dict[str, np.ndarray]:
        return {"squared_error_stiffness": np.full(design.dof, 400.0)}

    def torque(self, inputs) -> LawTorque:
        k = inputs.p["squared_error_stiffness"]
        acceleration = k * inputs.e + 2 * ca.sqrt(k) * inputs.e_dot
        return LawTorque(ca.mtimes(inputs.mass_matrix, inputs.a_ref) + inputs.nonlinear_effects,
                         -ca.mtimes(inputs.mass_matrix, acceleration), {SQUARED_ERROR.name: inputs.e**2})


@pytest.fixture
def registered(monkeypatch):
    """The one registry line: the tiny law with the FDO."""
    monkeypatch.setitem(REGISTRY, "tiny-fdo", ControllerSpec(SquaredErrorPD(), "fdo"))


@pytest.mark.slow
def test_a_tiny_law_with_the_fdo_reaches_sim_the_logs_report_and_the_c_header(registered, tmp_path, capfd):
    logs = tmp_path / "logs"
    assert main(["sim", "--controller", "tiny-fdo", "--duration", "1.5", "--log-dir", str(logs), "--json"]) == 0
    summary = json.loads(capfd.readouterr().out)
    assert [d["name"] for d in summary["diagnostics"]] == ["squared_error", "omega", "weight_norm", "tau_command"]
    assert summary["parameters"]["squared_error_stiffness"] == [400.0, 400.0]

    record = read_run_log(summary["log"]["mcap"])  # the MCAP: a topic of its own, with its values
    error = record.signals["q"] - record.signals["q_ref"]
    assert np.allclose(record.signals["squared_error"][1:], error[1:] ** 2, rtol=1e-12, atol=0)  # e² down to 1e-18
    messages = decoded(record.path)["/fdo_pin/tiny_fdo/squared_error"]
    assert list(messages[10][3].data) == record.signals["squared_error"][10].tolist()

    chunks = chunks_by_entity(summary["log"]["rrd"])  # the rrd: the same series
    assert np.array_equal(np.array(temporal_column(chunks["/fdo_pin/tiny_fdo/squared_error"], "Scalars:scalars")),
                          record.signals["squared_error"])

    assert main(["report", summary["log"]["mcap"], "--json"]) == 0  # report: recomputed from the log
    [reported] = json.loads(capfd.readouterr().out)
    assert reported["diagnostics"] == summary["diagnostics"] and reported["rms"] == summary["rms"]

    assert main(["codegen", "paper_2dof", "--controller", "tiny-fdo", "-o", str(tmp_path / "out")]) == 0
    header = (tmp_path / "out" / "paper_2dof_tiny_fdo_step.h").read_text()
    assert "#define PAPER_2DOF_TINY_FDO_DIAGNOSTICS_SQUARED_ERROR 0  /* [2] rad²: the squared tracking error e² */" \
        in header
    assert "_PARAM_SQUARED_ERROR_STIFFNESS" in header and "1/s²: k of the tiny law" in header
