"""Shared fixtures: URDF text builders for good and deliberately bad models, a design point by hand."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from fdo_pin.deploy.compile import CompilerMissing, find_compiler
from fdo_pin.model.catalog import SHIPPED_URDF_DIR

PAPER_URDF = SHIPPED_URDF_DIR / "paper_2dof.urdf"


def _compiler_problem() -> str | None:
    try:
        find_compiler()
    except CompilerMissing as missing:
        return missing.problem
    return None


# The compiled tier (generated C, the native plant, the wheel's `make`): skipped, with the reason,
# on a machine without a C compiler instead of failing. fdo-pin itself falls back there (tested).
needs_c_compiler = pytest.mark.skipif(_compiler_problem() is not None,
                                      reason=f"needs a C compiler ({_compiler_problem()})")


def native_step(robot, controller):
    """The step of ``controller`` (built with ``function_name=controller_prefix(...)``) compiled into its native
    library (:func:`fdo_pin.sim.native.native_library`), with the simulator's StepFunction signature: the
    generated C the native loop runs, called from a Python plant, so that a comparison differs in the plant only
    (and the C is compiled once for both)."""
    from fdo_pin.deploy.codegen import describe_generated
    from fdo_pin.deploy.compile import CompiledController
    from fdo_pin.sim.native import native_library

    return CompiledController(native_library(robot, controller).path, describe_generated(controller),
                              from_cache=True).step


def link(name: str, mass: str = "1.0", inertia: str = 'ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"',
         com: str = "0 0 0.1") -> str:
    return (f'<link name="{name}"><inertial><origin xyz="{com}"/><mass value="{mass}"/>'
            f"<inertia {inertia}/></inertial></link>")


def joint(name: str, parent: str, child: str, kind: str = "revolute", axis: str = "0 0 1",
          origin: str = "0 0 0.2", extra: str = "") -> str:
    return (f'<joint name="{name}" type="{kind}"><parent link="{parent}"/><child link="{child}"/>'
            f'<origin xyz="{origin}" rpy="0.1 0.2 0.3"/><axis xyz="{axis}"/>'
            f'<limit lower="-1.5" upper="1.5" effort="50" velocity="2"/>{extra}</joint>')


def robot_xml(*elements: str) -> str:
    return '<?xml version="1.0"?><robot name="test"><link name="base"/>' + "".join(elements) + "</robot>"


@pytest.fixture
def write_urdf(tmp_path: Path):
    """Write URDF text to ``tmp_path/name.urdf`` (and an optional sidecar) and return its path."""

    def write(text: str, name: str = "robot", sidecar: str | None = None) -> Path:
        path = tmp_path / f"{name}.urdf"
        path.write_text(text)
        if sidecar is not None:
            path.with_suffix(".toml").write_text(sidecar)
        return path

    return write


def tree_urdf() -> str:
    """A branched tree: a revolute trunk, two branches (one prismatic), one continuous joint."""
    return robot_xml(
        joint("trunk", "base", "l1", axis="0 0 1"), link("l1"),
        joint("left", "l1", "l2", axis="0 1 0", origin="0.1 0 0.2"), link("l2", mass="0.7"),
        joint("left_slide", "l2", "l3", kind="prismatic", axis="1 0 0"), link("l3", mass="0.3"),
        joint("right", "l1", "l4", kind="continuous", axis="0.6 0 0.8", origin="-0.1 0 0.2"), link("l4", mass="0.5"),
        joint("right_fixed", "l4", "l5", kind="fixed"), link("l5", mass="0.2"),
        joint("right_tip", "l5", "l6", axis="1 0 0"), link("l6", mass="0.4"),
    )


def design_by_hand():
    """A design point with round numbers, a joint without an effort limit and one with a narrow range, so that the
    default gains and fuzzy sets derived from it can be computed by hand (its bandwidth is the ideal drive's rule,
    ω_c,i = min(0.3/h, (½ τ_max,i / (M0_ii · 3 mrad))^½), tested in test_design.py) (:class:`fdo_pin.control.controllers.DesignPoint`)."""
    from fdo_pin.control.controllers import DesignPoint

    return DesignPoint(dof=2, inertia_scale=np.array([2.0, 0.25]), acceleration_authority=np.array([4.0, 300.0]),
                       effort_limit=np.array([40.0, np.inf]), viscous_friction=np.array([0.5, 0.0]),
                       coulomb_friction=np.array([0.3, 0.1]), control_period=2e-3, position_low=np.array([-1.0, 0.2]),
                       position_high=np.array([1.0, 1.4]), speed_max=np.array([0.5, 0.05]),
                       bandwidth=np.array([np.sqrt(0.5 * 40.0 / (2.0 * 3e-3)), 0.3 / 2e-3]), observer_period=2e-3)


@pytest.fixture(scope="module")
def paper_pd_log(tmp_path_factory) -> Path:
    """A 2 s paper-arm PD run's MCAP (no .rrd; 8 chunks: the latched one, then 250 samples each),
    one per test module, for tests that read, copy or damage a real log."""
    import dataclasses

    from fdo_pin.experiment import run
    from fdo_pin.model.robot import load_robot
    from fdo_pin.runlog import open_run_log
    from fdo_pin.sim.scenarios import make_scenario

    robot = load_robot("paper_2dof")
    scenario = dataclasses.replace(make_scenario(robot, "paper"), duration=2.0)
    with open_run_log(tmp_path_factory.mktemp("log"), robot.name, "pd", rrd=False) as opened:
        run(robot, "pd", scenario, sinks=opened.sinks)
    return opened.mcap_path


def unlimited_paper_arm(folder: Path) -> Path:
    """The paper's arm copied into ``folder`` with its sidecar declaring no effort limit (``inf``): an arm whose
    torque a wild gain can drive to overflow, so that its run stops (no table may raise a robot's limit)."""
    urdf = folder / PAPER_URDF.name
    urdf.write_bytes(PAPER_URDF.read_bytes())
    urdf.with_suffix(".toml").write_text(
        PAPER_URDF.with_suffix(".toml").read_text().replace("effort_limit = 100.0", "effort_limit = inf"))
    return urdf
