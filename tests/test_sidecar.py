"""The TOML sidecar beside a URDF: every field parsed and checked against its physical range, once."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fdo_pin.errors import FdoPinError
from fdo_pin.model.hardware import Hardware
from fdo_pin.model.sidecar import JOINT_RANGES, Sidecar, load_sidecar, sidecar_path_for


def write(tmp_path, text: str):
    path = tmp_path / "arm.toml"
    path.write_text(text)
    return path


def problem(path) -> str:
    with pytest.raises(FdoPinError) as error:
        load_sidecar(path)
    assert error.value.source == str(path)
    return error.value.problem


def test_every_section_is_read_with_its_values(tmp_path):
    path = write(tmp_path, """
[joints]
armature = [5.0, 0.5]
viscous_friction = 2
effort_limit = [100.0, inf]
[world]
gravity = [0.0, 0.0, -9.8]
[lock]
finger = 0.25
[controller]
kp = 400.0
[controller.pd]
kd = 3.0
""")
    sidecar = load_sidecar(path)
    assert sidecar.path == path and sidecar.gravity == (0.0, 0.0, -9.8) and sidecar.lock == {"finger": 0.25}
    assert sidecar.joints == {"armature": [5.0, 0.5], "viscous_friction": 2.0, "effort_limit": [100.0, math.inf]}
    assert type(sidecar.joints["viscous_friction"]) is float  # an integer in TOML is a number like any other
    assert sidecar.controller == {"kp": 400.0, "pd": {"kd": 3.0}} and sidecar.hardware == Hardware()


def test_no_file_is_an_empty_sidecar_and_its_path_is_the_urdfs_stem(tmp_path):
    assert load_sidecar(tmp_path / "none.toml") == Sidecar()
    assert sidecar_path_for(tmp_path / "arm.v2.urdf") == tmp_path / "arm.v2.toml"


def test_per_joint_values_from_a_scalar_a_list_of_the_movable_joints_or_of_all_joints():
    sidecar = Sidecar(joints={"armature": 0.5, "viscous_friction": [1.0, 2.0, 3.0], "coulomb_friction": [7.0, 9.0]})
    joints, every = ["a", "c"], ["a", "b", "c"]  # "b" is locked
    assert sidecar.per_joint("armature", joints, every, np.zeros(2)).tolist() == [0.5, 0.5]
    assert sidecar.per_joint("viscous_friction", joints, every, np.zeros(2)).tolist() == [1.0, 3.0]  # by name
    assert sidecar.per_joint("coulomb_friction", joints, every, np.zeros(2)).tolist() == [7.0, 9.0]
    default = np.array([4.0, 5.0])
    value = sidecar.per_joint("effort_limit", joints, every, default)
    assert value.tolist() == [4.0, 5.0] and value is not default  # a copy: the caller's default stays as it is
    with pytest.raises(FdoPinError, match=r"^arm.toml: \[joints\] armature has 4 values but the robot has 2 or 3 joints$"):
        Sidecar(path="arm.toml", joints={"armature": [1.0] * 4}).per_joint("armature", joints, every, default)


@pytest.mark.parametrize("key", sorted(JOINT_RANGES))
def test_each_joint_field_accepts_its_range_ends_and_refuses_just_beyond(tmp_path, key):
    low, high = JOINT_RANGES[key]
    assert load_sidecar(write(tmp_path, f"[joints]\n{key} = [{low!r}, {high!r}]\n")).joints[key] == [low, high]
    for beyond in (low - max(low, 1e-300) * 1e-9 if low else -1e-300, high * (1 + 1e-9)):
        message = problem(write(tmp_path, f"[joints]\n{key} = {beyond!r}\n"))
        assert message.startswith(f"[joints] {key} must be within {low:g} ≤ {key} ≤ {high:g} ") and message.endswith(
            f", got {beyond!r}")


def test_inf_is_no_limit_for_the_limits_only_and_nan_is_never_a_number(tmp_path):
    assert load_sidecar(write(tmp_path, "[joints]\nvelocity_limit = inf\n")).joints == {"velocity_limit": math.inf}
    assert problem(write(tmp_path, "[joints]\neffort_limit = -inf\n")) == "[joints] effort_limit must be a finite number, got -inf"
    assert problem(write(tmp_path, "[joints]\neffort_limit = 0.0\n")) == (
        "[joints] effort_limit must be within 0.001 ≤ effort_limit ≤ 1e+06 N·m or inf (no limit), got 0.0")
    assert problem(write(tmp_path, "[joints]\narmature = inf\n")) == "[joints] armature must be a finite number, got inf"
    assert problem(write(tmp_path, "[joints]\nvelocity_limit = nan\n")) == (
        "[joints] velocity_limit must be a finite number, got nan")
    assert problem(write(tmp_path, "[joints]\narmature = true\n")) == "[joints] armature must be a finite number, got True"
    assert problem(write(tmp_path, "[joints]\narmature = [1.0, '2']\n")) == (
        "[joints] armature must be a finite number, got '2'")


@pytest.mark.parametrize("text, message", [
    ("[joints]\nfriction = 1.0\n", "[joints] unknown key(s) ['friction']; expected ['armature', 'coulomb_friction', "
                                   "'effort_limit', 'velocity_limit', 'viscous_friction']"),
    ("[world]\ngravity = [0, 0, -9.81]\nwind = 1\n", "[world] unknown key(s) ['wind']; expected ['gravity']"),
    ("[world]\ngravity = [0, -9.81]\n", "[world] gravity must be a list of 3 numbers, got [0, -9.81]"),
    ("[world]\ngravity = -9.81\n", "[world] gravity must be a list of 3 numbers, got -9.81"),
    ("[world]\ngravity = [0, 0, nan]\n", "[world] gravity must be a finite number, got nan"),
    ("[lock]\nfinger = 'open'\n", "[lock] finger must be a finite number, got 'open'"),
    ("[limits]\n", "unknown section(s) ['limits']; expected ['controller', 'hardware', 'joints', 'lock', 'world']"),
])
def test_a_bad_field_is_one_line_naming_the_file_and_the_key(tmp_path, text, message):
    assert problem(write(tmp_path, text)) == message
