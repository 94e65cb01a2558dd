"""Section 6 of the paper: Table 1's ordering and reductions, and the FDO's estimate."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import needs_c_compiler

from fdo_pin.campaigns.paper import SECTION6_CONTROLLERS, format_report, section6
from fdo_pin.experiment import run

pytestmark = [needs_c_compiler, pytest.mark.slow]


def _native_runner(robot, controller, scenario):
    """A run as `fdo-pin paper` makes it by default (the native plant, the whole loop compiled), without a log."""
    outcome = run(robot, controller, scenario, plant="native")
    outcome.summary["log"] = None
    return outcome


@pytest.fixture(scope="module")
def table():
    outcomes = {}

    def runner(robot, controller, scenario):
        outcomes[controller] = _native_runner(robot, controller, scenario)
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
