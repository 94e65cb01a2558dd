"""Controllers: a control law, optionally with a disturbance observer, as one CasADi step.

Adding a controller means one law file and one registry line below.
"""

from __future__ import annotations

from ..dynamics import TreeModel
from ..errors import FdoPinError
from ..fuzzy import RuleBase
from ..observers import FuzzyDisturbanceObserver, NonlinearDisturbanceObserver
from ..robot import Robot
from .adaptive_ntsmc import AdaptiveNTSMC
from .base import Controller, DesignPoint, build_step
from .computed_torque import ComputedTorque
from .feng_ntsmc import FengNTSMC
from .pd import PD

# name -> (law, observer kind, what it is)
REGISTRY = {
    "fdo-ntsmc": (AdaptiveNTSMC(), "fdo", "the proposed law (eqs. 16–22) with the FDO"),
    "ntsmc": (AdaptiveNTSMC(), None, "the proposed law without an observer"),
    "fdo-pd": (PD(), "fdo", "PD with the FDO (D22)"),
    "ndo-ntsmc": (FengNTSMC(), "ndo", "Feng-type NTSMC with the NDO (D17–D21)"),
    "ndo-adaptive-ntsmc": (AdaptiveNTSMC(), "ndo", "ablation: the proposed law with the NDO in place of the FDO"),
    "pd": (PD(), None, "conventional PD (D22 without observer)"),
    "computed-torque": (ComputedTorque(), None, "computed torque on the nominal model"),
}


def default_rule_base(dof: int) -> str:
    """The paper's full-state rule base for up to 2 joints, per-joint above (equations.md §8)."""
    return "full-state" if dof <= 2 else "per-joint"


def build_controller(
    robot: Robot, name: str, rule_base: str | None = None, function_name: str | None = None
) -> Controller:
    """Build controller ``name`` over ``robot``'s nominal model (see :data:`REGISTRY`)."""
    if name not in REGISTRY:
        raise FdoPinError(name, f"unknown controller; choose from {', '.join(REGISTRY)}")
    law, observer_kind, _ = REGISTRY[name]
    observer = None
    if observer_kind == "fdo":
        observer = FuzzyDisturbanceObserver(RuleBase(rule_base or default_rule_base(robot.dof), robot.dof))
    elif observer_kind == "ndo":
        observer = NonlinearDisturbanceObserver()
    return build_step(name, TreeModel.from_robot(robot), law, observer, function_name)


__all__ = ["REGISTRY", "Controller", "DesignPoint", "build_controller", "default_rule_base"]
