"""``--config FILE.toml``: the tables read once, the [scenario] overrides checked key by key, and a run refused
before it is allocated when it cannot fit in memory or in time."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from fdo_pin.config import (
    MAX_DT_S,
    MAX_PLANT_SUBSTEPS,
    MIN_DT_S,
    RECORD_FLOATS_PER_JOINT,
    RunConfig,
    check_run_size,
    load_config,
    override_scenario,
)
from fdo_pin.errors import FdoPinError
from fdo_pin.model.robot import load_robot
from fdo_pin.sim.scenarios import make_scenario
from fdo_pin.sim.sensors import Quantization, SensorNoise


@pytest.fixture(scope="module")
def paper():
    robot = load_robot("paper_2dof")
    return robot, make_scenario(robot, "paper")


def test_no_config_is_empty_and_a_file_gives_its_four_tables(tmp_path):
    assert load_config(None) == RunConfig()
    path = tmp_path / "run.toml"
    path.write_text("[controller]\nkp = 10.0\n[controller.pd]\nkd = 2.0\n[scenario]\nduration = 2\n"
                    "[operating_range]\nvelocity_max = 0.5\n[hardware]\nlatency_s = 0.002\n")
    config = load_config(path)
    assert config == RunConfig(path, {"kp": 10.0, "pd": {"kd": 2.0}}, {"duration": 2}, {"velocity_max": 0.5},
                               {"latency_s": 0.002})


def test_a_missing_file_a_bad_section_and_a_bad_hardware_key_are_refused_at_load(tmp_path):
    with pytest.raises(FdoPinError, match=r"run.toml: no such config file$"):
        load_config(tmp_path / "run.toml")
    path = tmp_path / "run.toml"
    path.write_text("[scenarios]\n")
    with pytest.raises(FdoPinError, match=r"unknown section\(s\) \['scenarios'\]; expected \['controller', "
                                          r"'hardware', 'operating_range', 'scenario'\]$"):
        load_config(path)
    path.write_text("[hardware]\nlatency = 0.002\n")
    with pytest.raises(FdoPinError) as refused:
        load_config(path)
    assert refused.value.source == str(path) and "latency" in refused.value.problem


def test_the_overrides_set_what_they_name_and_nothing_else(paper):
    _, scenario = paper
    updated = override_scenario(scenario, {"duration": 2, "dt": 2e-3, "seed": 7.0, "substeps": 3,
                                           "position_noise_std": 1e-4, "encoder_resolution": 1e-5}, "cfg")
    assert (updated.duration, updated.dt, updated.seed, updated.substeps) == (2.0, 2e-3, 7, 3)
    assert type(updated.seed) is int and type(updated.substeps) is int
    assert updated.noise == SensorNoise(1e-4, 0.0, 7) and updated.quantization == Quantization(1e-5)
    assert dataclasses.replace(updated, duration=scenario.duration, dt=scenario.dt, seed=scenario.seed,
                               substeps=scenario.substeps, noise=scenario.noise,
                               quantization=scenario.quantization) == scenario
    unchanged = override_scenario(scenario, {"position_noise_std": 0, "velocity_noise_std": 0.0,
                                             "encoder_resolution": 0}, "cfg")
    assert unchanged == scenario  # zeros are "none"
    assert override_scenario(scenario, {"dt": MIN_DT_S}, "cfg").dt == MIN_DT_S
    assert override_scenario(scenario, {"dt": MAX_DT_S}, "cfg").dt == MAX_DT_S == 1.0


@pytest.mark.parametrize("values, message", [
    ({"length": 2}, "unknown scenario setting(s) ['length']; known: ['dt', 'duration', 'encoder_resolution', "
                    "'position_noise_std', 'seed', 'substeps', 'velocity_noise_std']"),
    ({"duration": True}, "scenario duration must be a finite number, got True"),
    ({"duration": "2"}, "scenario duration must be a finite number, got '2'"),
    ({"dt": float("nan")}, "scenario dt must be a finite number, got nan"),
    ({"duration": 0}, "scenario duration must be positive, got 0"),
    ({"dt": -1e-3}, "scenario dt must be positive, got -0.001"),
    ({"dt": 0.99e-6}, "scenario dt = 9.9e-07 s is below 1e-06 s (log stamps are integer ns; no arm's control loop "
                      "runs faster than 1 MHz)"),
    ({"dt": 1.0 + 1e-12}, "scenario dt = 1 s is above 1 s (no arm's control loop runs slower than 1 Hz)"),
    ({"velocity_noise_std": -1e-9}, "scenario velocity_noise_std must be non-negative, got -1e-09"),
    ({"seed": 1.5}, "scenario seed must be an integer, got 1.5"),
    ({"substeps": 0}, "scenario substeps must be a positive integer, got 0"),
    ({"substeps": 2.5}, "scenario substeps must be a positive integer, got 2.5"),
    ({"duration": 1e-3, "dt": 2e-3}, "scenario dt = 0.002 s exceeds the duration 0.001 s"),
])
def test_a_bad_override_is_one_line_naming_the_config(paper, values, message):
    with pytest.raises(FdoPinError) as refused:
        override_scenario(paper[1], values, "run.toml")
    assert refused.value.source == "run.toml" and refused.value.problem == message


def test_a_seed_for_the_random_scenario_is_refused_not_ignored(paper):
    robot, _ = paper
    with pytest.raises(FdoPinError, match="scenario seed does not apply to the random scenario"):
        override_scenario(make_scenario(robot, "random", seed=3), {"seed": 4}, "cfg")


def test_a_run_too_large_for_memory_is_refused_by_the_record_size_by_hand(paper, monkeypatch):
    robot, scenario = paper
    long = dataclasses.replace(scenario, duration=999.999, dt=1e-3)  # 1,000,000 samples
    needed = 1_000_000 * RECORD_FLOATS_PER_JOINT * 2 * 8
    monkeypatch.setattr("fdo_pin.config.available_memory_bytes", lambda: needed)
    check_run_size(robot, long, "cfg")  # exactly what is available: accepted
    monkeypatch.setattr("fdo_pin.config.available_memory_bytes", lambda: needed - 1)
    with pytest.raises(FdoPinError) as refused:
        check_run_size(robot, long, "cfg")
    assert refused.value.problem == (f"999.999 s at dt = 0.001 s is 1,000,000 samples, whose record needs about "
                                     f"{needed / 2**30:.3g} GiB of memory; {(needed - 1) / 2**30:.3g} GiB are available")
    monkeypatch.setattr("fdo_pin.config.available_memory_bytes", lambda: None)
    check_run_size(robot, long, "cfg")  # unknown memory: not refused on that ground


def test_a_run_too_long_for_the_plant_is_refused_by_its_substeps(paper, monkeypatch):
    robot, scenario = paper
    monkeypatch.setattr("fdo_pin.config.available_memory_bytes", lambda: None)
    samples = MAX_PLANT_SUBSTEPS // 4  # at 4 substeps per period: exactly the limit
    at_limit = dataclasses.replace(scenario, duration=(samples - 1) * 1e-3, dt=1e-3, substeps=4)
    assert np.isclose(at_limit.duration / at_limit.dt + 1, samples, rtol=1e-12)
    check_run_size(robot, dataclasses.replace(at_limit, duration=at_limit.duration * (1 - 1e-9)), "cfg")
    beyond = dataclasses.replace(at_limit, duration=at_limit.duration * 1.001)
    with pytest.raises(FdoPinError) as refused:
        check_run_size(robot, beyond, "cfg")
    assert refused.value.problem.endswith("× 4 substeps = 1.001e+10 plant substeps, more than the 1e+10 fdo-pin runs "
                                          "(hours to days of wall time)")
    assert refused.value.problem.startswith(f"{(beyond.duration / 1e-3 + 1):,.0f} samples")
    huge = dataclasses.replace(at_limit, duration=1e300)
    with pytest.raises(FdoPinError, match=r"^cfg: 1e\+303 samples × 4 substeps = 4e\+303 plant substeps"):
        check_run_size(robot, huge, "cfg")
