"""Section 6 of the paper: its gains, Table 1's ordering and reductions, and the FDO's estimate."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from conftest import needs_c_compiler

import fdo_pin.campaigns
from fdo_pin.campaigns.paper import PAPER_GAINS, SECTION6_CONTROLLERS, format_report, paper_gains, section6
from fdo_pin.cli import main
from fdo_pin.control.controllers import build_controller
from fdo_pin.control.gains import controller_values
from fdo_pin.experiment import run
from fdo_pin.model.robot import load_robot

pytestmark = [needs_c_compiler, pytest.mark.slow]

# The paper's gains by hand from docs/method.md §8 (D10, D12, D17, D19, D21 to D24): the controllers
# know no friction (it is part of D(t)), the printed sgn switching and exact power.
PAPER_BY_HAND = {
    "effort_limit": 100.0, "friction_viscous": 0.0, "friction_coulomb": 0.0,
    "sigma": 250.0, "eta": 200000.0, "weight_bound": 100.0, "basis_on_reference": 0, "normalized_adaptation": 0,
    "fuzzy_centres": [-1.0, 0.0, 1.0, -1.0, 0.0, 1.0, -0.6, 0.0, 0.6, -0.6, 0.0, 0.6],
    "fuzzy_widths": [0.8, 0.8, 0.5, 0.5], "ndo_gain": 65.0,
    "alpha": 3.0, "beta": 5.0, "exp_g": 7, "exp_h": 3, "exp_p": 5, "exp_q": 3,
    "epsilon": 0.3, "k": 10.0, "c": 5.0, "phi": 0.0, "delta": 0.0,
    "c1": 0.9, "exp_alpha": 3, "exp_beta": 5, "gamma": 5.0,
    "kp": 400.0, "kd": 100.0, "gravity_compensation": 0,
}


def _native_runner(robot, controller, scenario, overrides=None, source="config"):
    """A run as `fdo-pin paper` makes it by default (the native plant, the whole loop compiled), without a log."""
    outcome = run(robot, controller, scenario, overrides, source, plant="native")
    outcome.summary["log"] = None
    return outcome


@pytest.fixture(scope="module")
def table():
    outcomes = {}

    def runner(robot, controller, scenario, overrides, source):
        assert source == PAPER_GAINS
        outcomes[controller] = _native_runner(robot, controller, scenario, overrides, source)
        return outcomes[controller]

    return section6(runner), outcomes


def test_table1_ordering_and_reduction_vs_fdo_pd(table):
    result, _ = table
    rms = {row["controller"]: np.array(row["rms"]) for row in result["rows"]}
    assert np.all(rms["fdo-ntsmc"] < rms["ndo-ntsmc"]) and np.all(rms["ndo-ntsmc"] < rms["fdo-pd"])
    assert np.all(np.array(result["reductions"]["vs_fdo_pd"]) >= 0.95)
    assert [row["controller"] for row in result["rows"]] == list(SECTION6_CONTROLLERS)
    assert result["rows"][0]["paper_rms"] == [0.000424, 0.000424]
    assert np.allclose(result["paper_reductions"]["vs_fdo_pd"], [1 - 0.000424 / 0.024595, 1 - 0.000424 / 0.0156])


def test_fdo_estimates_the_disturbance_within_ten_percent(table):
    _, outcomes = table
    summary = outcomes["fdo-ntsmc"].summary
    for estimation, disturbance in zip(summary["disturbance_estimation_rms"], summary["disturbance_rms"]):
        assert estimation <= 0.1 * disturbance


def test_fdo_estimate_window_excludes_point_two_seconds_after_each_edge(table):
    _, outcomes = table
    record = outcomes["fdo-ntsmc"].record
    t = record.t
    window = (t >= 1.0) & ~np.any([(t >= e) & (t < e + 0.2) for e in (1.0, 3.0, 5.0, 7.0, 9.0)], axis=0)
    residual = record.signals["td"][window] - record.signals["omega"][window]
    assert np.allclose(np.sqrt(np.mean(residual**2, axis=0)), outcomes["fdo-ntsmc"].summary["disturbance_estimation_rms"])


def test_the_ordering_finding_says_reproduced_exactly_when_the_ordering_holds(table):
    result, _ = table
    assert result["findings"][0] == "ordering FDO-NTSMC < NDO-NTSMC < FDO-PD on both joints: reproduced"
    assert not any("NOT reproduced" in finding for finding in result["findings"])


def test_report_prints_the_table_beside_the_papers_numbers(table):
    result, _ = table
    text = format_report({"section6": result, "section7": _section7_stub(), "section7_platform": _section7_stub()})
    lines = text.splitlines()
    for row in result["rows"]:  # every controller's RMS, as computed, on its own line
        line = next(line for line in lines if line.split()[:1] == [row["controller"]])
        assert f"{row['rms'][0]:.3e}" in line and f"{row['rms'][1]:.3e}" in line
    assert "4.240e-04  4.240e-04" in text and "paper 98.28 %  97.28 %" in text


def _section7_stub():
    return {"robot": "paper_3joint", "locked": {"joint3": 0.0}, "hardware": {}, "scenario": {"dt": 0.003}, "rows": [],
            "torque_oscillation_reduction": [0.1, 0.2], "paper_torque_oscillation_reduction": 0.58, "findings": []}


def test_the_shipped_paper_gains_are_the_papers_and_ship_in_the_package():
    assert PAPER_GAINS.parent == Path(fdo_pin.campaigns.__file__).parent  # package data (pyproject, test_package)
    assert paper_gains() == PAPER_BY_HAND
    assert "[controller" not in load_robot("paper_2dof").sidecar_path.read_text()  # the arm's own sidecar: no gains


def test_section6_runs_with_the_paper_gains_and_sim_with_the_designed_ones(table, capsys):
    result, _ = table
    for name in SECTION6_CONTROLLERS:  # every parameter the paper gives, as the run used it
        used = result["parameters"][name]
        given = {key: value for key, value in PAPER_BY_HAND.items() if key in used}
        assert given and all(np.array_equal(np.broadcast_to(value, np.shape(used[key])), used[key])
                             for key, value in given.items()), name
    robot = load_robot("paper_2dof")
    designed = controller_values(robot, build_controller(robot, "fdo-ntsmc"), 1e-3)
    assert main(["sim", "paper_2dof", "--duration", "0.05", "--no-log", "--json"]) == 0
    parameters = json.loads(capsys.readouterr().out)["parameters"]
    assert parameters == {key: value.tolist() for key, value in designed.items()}
    assert parameters["k"] != result["parameters"]["fdo-ntsmc"]["k"] and min(parameters["phi"]) > 0


def test_a_bad_value_in_the_paper_gains_is_refused_in_one_line_before_any_run(monkeypatch, tmp_path, capfd):
    from fdo_pin.campaigns import paper

    bad = tmp_path / "paper_gains.toml"
    bad.write_text(PAPER_GAINS.read_text().replace("\nk = 10.0 ", "\nk = -10.0 ", 1))
    monkeypatch.setattr(paper, "PAPER_GAINS", bad)
    assert main(["paper", "--log-dir", str(tmp_path / "logs")]) == 2
    out, err = capfd.readouterr()
    assert out == "" and err == f"fdo-pin: {bad}: [controller] parameter 'k' is outside its range 0 ≤ k ≤ 4e+12 1/s²: got -10\n"
    assert not (tmp_path / "logs").exists()
