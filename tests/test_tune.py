"""`fdo-pin tune`: the search space from the model, the objective, the TOML it writes, and a short
search on the paper arm whose gains beat its designed defaults on held-out seeds."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from test_output import strict_loads

from fdo_pin.campaigns.paper import paper_gains
from fdo_pin.campaigns.tune import (
    STABILITY_CAPS,
    Evaluation,
    gain_table,
    search_space,
    tuned_toml,
)
from fdo_pin.cli import main
from fdo_pin.config import load_config
from fdo_pin.control.controllers import build_controller
from fdo_pin.control.gains import controller_values
from fdo_pin.control.parameters import Parameter, ParameterLayout
from fdo_pin.model.robot import load_robot


def _start(robot_name: str, controller_name: str, dt: float = 1e-3, overrides=None):
    robot = load_robot(robot_name)
    controller = build_controller(robot, controller_name)
    return robot, controller, controller_values(robot, controller, dt, overrides, "test")


def test_the_space_spans_a_decade_each_way_per_joint_within_the_observer_stability_rules():
    robot, controller, start = _start("ur5", "fdo-ntsmc")
    space = {d.name: d for d in search_space(controller, start)}
    searched = {d.parameter for d in space.values()}
    assert searched.isdisjoint({"control_period", "effort_limit", "friction_viscous", "friction_coulomb",
                                "fuzzy_centres", "fuzzy_widths"})
    assert {f"k[{i}]" for i in range(6)} <= set(space) and "c" in space  # per joint where per joint
    k = space["k[2]"]
    assert math.isclose(k.low, start["k"][2] / 10) and math.isclose(k.high, start["k"][2] * 10)
    h = start["control_period"][0]
    assert space["sigma[0]"].high == pytest.approx(STABILITY_CAPS["sigma"][0] / h)  # h·σ ≤ 1 < 2
    assert space["eta[0]"].high == pytest.approx(STABILITY_CAPS["eta"][0] / h**2)  # h²η ≤ 1.9 < 2 ≤ 4 − 2hσ
    assert (space["exp_g"].low, space["exp_g"].high, space["exp_h"].low, space["exp_h"].high) == (3, 11, 1, 7)
    assert space["exp_g"].odd and not k.odd
    _, paper, paper_start = _start("paper_2dof", "fdo-ntsmc", overrides=paper_gains())  # the paper's sgn law: φ = δ = 0
    # stay as printed
    assert not {d.parameter for d in search_space(paper, paper_start)} & {"phi", "delta"}


def test_a_trial_with_a_failed_or_saturating_run_is_rejected():
    def row(seed, error, chatter=0.0, saturated=0.0, status="ok"):
        return {"seed": seed, "status": status, "message": "run stopped" if status != "ok" else "",
                "max_abs_error_after_1s": error, "chatter": chatter, "saturated_fraction": saturated}

    rows = [row(s, 0.001 * (s + 1), chatter=0.01) for s in range(20)]
    good = Evaluation.of(rows, weight=2.0)
    assert good.rejected is None
    assert good.objective == pytest.approx(np.percentile([0.001 * (s + 1) for s in range(20)], 95) + 2.0 * 0.01)
    assert "1 of 21 runs failed (seed 99: run stopped)" in Evaluation.of(rows + [row(99, math.nan, status="failed")],
                                                                      1.0).rejected
    assert Evaluation.of(rows + [row(98, 0.001, saturated=0.5)], 1.0).rejected.startswith("saturates")


def test_the_tuned_file_gives_back_exactly_the_tuned_gains(tmp_path):
    robot, controller, start = _start("panda", "ntsmc")
    tuned = {name: np.array(value, dtype=float) for name, value in start.items()}
    tuned["k"] *= 1.7
    tuned["exp_p"] = np.array([7.0])
    tuned["exp_q"] = np.array([5.0])
    tuned["effort_limit"][0] = 0.5 * tuned["effort_limit"][0]  # a lowered limit (raising one is refused)
    path = tmp_path / "tuned.toml"
    path.write_text(tuned_toml("ntsmc", controller.layout, tuned, ["a comment"]))
    config = load_config(path)
    again = controller_values(robot, controller, 1e-3, config.controller, path)
    assert all(np.array_equal(again[name], tuned[name]) for name in tuned)


def test_integers_in_the_tuned_file_are_the_odd_parameters_not_a_name_prefix():
    layout = ParameterLayout((Parameter("n", "-", "an odd count", constraint="odd", bounds=(1, 9)),
                              Parameter("exp_rate", "1/s", "a positive rate", bounds=(0, 10)),
                              Parameter("k", "-", "a gain", per_joint=True, bounds=(0, 10))), 2)
    table = gain_table({"control_period": np.array([1e-3]), "n": np.array([5.0]), "exp_rate": np.array([3.0]),
                        "k": np.array([1.0, 2.0])}, layout)
    assert table == {"n": 5, "exp_rate": 3.0, "k": [1.0, 2.0]}
    assert isinstance(table["n"], int) and isinstance(table["exp_rate"], float)
    assert "n = 5\nexp_rate = 3.0\n" in tuned_toml("x", layout, {"n": np.array([5.0]), "exp_rate": np.array([3.0])}, [])


def _search_must_not_run(*_, **__):
    raise AssertionError("a trial was run for bad input")


@pytest.mark.parametrize("case", ["a read-only system folder", "a file in the path", "no folder", "a file there"])
def test_tune_refuses_an_output_it_cannot_create_before_any_trial(tmp_path, capfd, monkeypatch, case):
    monkeypatch.setattr("fdo_pin.campaigns.cluster.dask_client", _search_must_not_run)
    monkeypatch.setattr("fdo_pin.campaigns.tune.search", _search_must_not_run)
    (tmp_path / "afile").write_text("x")
    output, message = {"a read-only system folder": ("/sys/fdo-pin-tuned.toml", "cannot be written ("),
                       "a file in the path": (tmp_path / "afile" / "t.toml", f"no folder {tmp_path / 'afile'}"),
                       "no folder": (tmp_path / "none" / "t.toml", f"no folder {tmp_path / 'none'}"),
                       "a file there": (tmp_path / "afile", "already exists")}[case]
    if case == "a read-only system folder" and not Path("/sys").is_dir():
        pytest.skip("no /sys")
    assert main(["tune", "paper_2dof", "-o", str(output), "--trials", "1", "--runs-per-trial", "1", "--held-out", "1",
                 "--workers", "1", "--json"]) == 2
    stdout, stderr = capfd.readouterr()
    assert stdout == "" and stderr.startswith(f"fdo-pin: {output}: {message}") and len(stderr.splitlines()) == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["afile"] and (tmp_path / "afile").read_text() == "x"
    assert not Path("/sys/fdo-pin-tuned.toml").exists()


def test_tune_on_the_paper_arm_beats_its_designed_gains_on_held_out_seeds(tmp_path, capfd):
    out = tmp_path / "tuned.toml"
    args = ["tune", "paper_2dof", "--trials", "9", "--runs-per-trial", "6", "--held-out", "6", "--workers", "2",
            "-o", str(out)]  # the start alone, then two batches of 4; 3 runs per trial fit the search seeds only
    assert main([*args, "--json"]) == 0
    document = strict_loads(capfd.readouterr().out)
    held = document["held_out"]
    assert held["seeds"] == list(range(1_000_000, 1_000_006))  # none of the search's seeds 0..5
    assert held["tuned"]["rejected"] is None and held["tuned"]["objective"] < held["start"]["objective"]
    assert held["tuned_better"] and document["trials"]["completed"] >= 1
    assert document["best"]["evaluation"]["objective"] <= document["start"]["objective"]  # trial 0 is the start
    tuned = load_config(out).controller["fdo-ntsmc"]
    assert tuned["k"] == document["gains"]["k"]["tuned"]
    assert main(["sim", "paper_2dof", "--scenario", "random", "--seed", "1000000", "--config", str(out), "--no-log",
                 "--json"]) == 0  # sim takes the file ...
    assert strict_loads(capfd.readouterr().out)["parameters"]["k"] == tuned["k"]
    assert main(args) == 2  # ... and tune never writes over it
    assert "already exists" in capfd.readouterr().err
