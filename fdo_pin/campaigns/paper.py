"""Reproduce the paper's two result sections and say plainly where the numbers differ.

* Section 6 (Table 1): the 2-DOF arm, scenario ``paper``; FDO-NTSMC, FDO-PD and NDO-NTSMC as in the
  paper, plus NTSMC, PD and the ablation (the proposed law with the NDO in place of the FDO), each
  with the paper's gains (:data:`PAPER_GAINS`, over the arm's designed defaults).
  Reductions are ``1 − RMS(FDO-NTSMC)/RMS(other)`` per joint; the paper's are recomputed from its
  Table 1 (joint 1: 98.28 % vs FDO-PD, 73.73 % vs NDO-NTSMC; joint 2: 97.28 %, 66.64 %; see
  docs/method.md §8, "Table 1's arithmetic").
* Section 7: the 3-joint arm with its first two joints (joint 3 locked at 0, as "only the first two
  joints are used"), scenario ``section7`` with the 5 N·m step; FDO-NTSMC vs NTSMC vs PD; the joint-2
  error at the paper's 70 s checkpoint and the reduction in torque oscillation (high-frequency torque
  RMS, :mod:`fdo_pin.sim.metrics`) of FDO-NTSMC against NTSMC, which the paper puts at 58 %. Run
  twice: on the ideal drive, and on a model of the paper's platform (:data:`PAPER_PLATFORM`: its
  encoders sampled every 3 ms, one 3 ms period of latency over its serial link and CAN bus, a
  14-bit encoder differenced for the velocity), with gains designed for each.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import replace
from pathlib import Path

import numpy as np

from ..experiment import RunOutcome
from ..model.hardware import Hardware
from ..model.robot import load_robot
from ..sim.scenarios import make_scenario
from ..tomlfile import read_tables

PAPER_TABLE1 = {  # RMS tracking error, rad (joint 1, joint 2)
    "fdo-ntsmc": [0.000424, 0.000424],
    "fdo-pd": [0.024595, 0.015600],
    "ndo-ntsmc": [0.001614, 0.001271],
}
SECTION6_CONTROLLERS = ("fdo-ntsmc", "ndo-ntsmc", "fdo-pd", "ntsmc", "pd", "ndo-adaptive-ntsmc")
SECTION7_CONTROLLERS = ("fdo-ntsmc", "ntsmc", "pd")
SECTION7_CHECKPOINT_S = 70.0
PAPER_SECTION7_JOINT2_ERROR = {"pd": 0.097, "fdo-ntsmc": 0.033, "ntsmc": 0.054}  # rad at 70 s
PAPER_TORQUE_OSCILLATION_REDUCTION = 0.58
PAPER_PLATFORM = Hardware(feedback_period_s=3e-3, latency_s=3e-3, encoder_bits=14, velocity="difference",
                          source="the paper's platform")

PAPER_GAINS = Path(__file__).with_name("paper_gains.toml")  # the paper's gains (docs/method.md §8, D24)

# (robot, controller, scenario[, overrides, source]) -> outcome, as fdo_pin.experiment.run takes them
Runner = Callable[..., RunOutcome]


def paper_gains() -> Mapping:
    """The ``[controller]`` table of :data:`PAPER_GAINS`, a layer over the designed defaults checked
    as a ``--config`` one is (:mod:`fdo_pin.control.gains`) when a run applies it."""
    return read_tables(PAPER_GAINS, ("controller",)).get("controller", {})


def _reduction(ours: list[float], other: list[float]) -> list[float]:
    return [1.0 - a / b for a, b in zip(ours, other)]


def section6(run: Runner) -> dict:
    """Table 1 beside the paper's, with reductions and every parameter."""
    robot = load_robot("paper_2dof")
    scenario = make_scenario(robot, "paper")
    gains = paper_gains()
    outcomes = {name: run(robot, name, scenario, gains, PAPER_GAINS) for name in SECTION6_CONTROLLERS}
    rms = {name: outcome.summary["rms"] for name, outcome in outcomes.items()}
    reductions = {
        "vs_fdo_pd": _reduction(rms["fdo-ntsmc"], rms["fdo-pd"]),
        "vs_ndo_ntsmc": _reduction(rms["fdo-ntsmc"], rms["ndo-ntsmc"]),
    }
    paper_reductions = {
        "vs_fdo_pd": _reduction(PAPER_TABLE1["fdo-ntsmc"], PAPER_TABLE1["fdo-pd"]),
        "vs_ndo_ntsmc": _reduction(PAPER_TABLE1["fdo-ntsmc"], PAPER_TABLE1["ndo-ntsmc"]),
    }
    findings = []
    ordered = all(rms["fdo-ntsmc"][j] < rms["ndo-ntsmc"][j] < rms["fdo-pd"][j] for j in range(2))
    findings.append(
        "ordering FDO-NTSMC < NDO-NTSMC < FDO-PD on both joints: "
        + ("reproduced" if ordered else "NOT reproduced")
    )
    for j in range(2):
        ratio = rms["fdo-ntsmc"][j] / PAPER_TABLE1["fdo-ntsmc"][j]
        findings.append(
            f"joint {j + 1}: FDO-NTSMC RMS {rms['fdo-ntsmc'][j]:.3g} rad is {ratio:.2g}× the paper's "
            f"{PAPER_TABLE1['fdo-ntsmc'][j]:g}; the magnitudes depend on parameters the paper does not give "
            "(docs/method.md §8) and are not claimed to match"
        )
    return {
        "robot": robot.name,
        "scenario": scenario.describe(),
        "rows": [
            {"controller": name, "rms": rms[name], "paper_rms": PAPER_TABLE1.get(name),
             "max_abs_error_steady": outcomes[name].summary["max_abs_error_steady"],
             "torque_hf_rms": outcomes[name].summary["torque_hf_rms"],
             "disturbance_estimation_rms": outcomes[name].summary["disturbance_estimation_rms"],
             "log": outcomes[name].summary["log"]}
            for name in SECTION6_CONTROLLERS
        ],
        "reductions": reductions,
        "paper_reductions": paper_reductions,
        "findings": findings,
        "parameters": {name: outcome.summary["parameters"] for name, outcome in outcomes.items()},
    }


def section7(run: Runner, hardware: Hardware = Hardware()) -> dict:
    """The experiment section on ``hardware``: joint-2 error at 70 s and torque-oscillation reduction."""
    robot = load_robot("paper_3joint", lock={"joint3": 0.0})
    scenario = replace(make_scenario(robot, "section7"), hardware=hardware)
    outcomes = {name: run(robot, name, scenario) for name in SECTION7_CONTROLLERS}
    index = int(round(SECTION7_CHECKPOINT_S / scenario.dt))
    joint2_error = {}
    for name, outcome in outcomes.items():
        signals = outcome.record.signals
        joint2_error[name] = float(abs(signals["q"][index, 1] - signals["q_ref"][index, 1]))
    hf = {name: outcome.summary["torque_hf_rms"] for name, outcome in outcomes.items()}
    oscillation_reduction = _reduction(hf["fdo-ntsmc"], hf["ntsmc"])
    mean_reduction = float(np.mean(oscillation_reduction))
    if mean_reduction < 0:
        verdict = (f"NOT reproduced: FDO-NTSMC's high-frequency torque is {-100 * mean_reduction:.0f} % higher than "
                   f"NTSMC's (joint mean), where the paper reports {100 * PAPER_TORQUE_OSCILLATION_REDUCTION:.0f} % lower")
    else:
        verdict = (f"{100 * mean_reduction:.0f} % (joint mean) against the paper's "
                   f"{100 * PAPER_TORQUE_OSCILLATION_REDUCTION:.0f} %")
    drive = "the ideal drive" if hardware.ideal else "the model of the paper's platform"
    findings = [
        f"torque oscillation reduction of FDO-NTSMC vs NTSMC on {drive}: {verdict}",
        "joint-2 error at 70 s: the paper's are measured on hardware with a 10 s start-up latency and 30 Hz "
        "feedback; this is a simulation of the arm with assumed inertias, so only the ordering is comparable",
    ]
    ordered = joint2_error["fdo-ntsmc"] < joint2_error["ntsmc"] < joint2_error["pd"]
    findings.append("ordering FDO-NTSMC < NTSMC < PD at 70 s: " + ("reproduced" if ordered else "NOT reproduced"))
    return {
        "robot": robot.name,
        "locked": robot.locked,
        "hardware": hardware.table(),
        "scenario": scenario.describe(),
        "rows": [
            {"controller": name, "joint2_error_at_70s": joint2_error[name],
             "paper_joint2_error_at_70s": PAPER_SECTION7_JOINT2_ERROR[name], "rms": outcomes[name].summary["rms"],
             "torque_hf_rms": hf[name], "log": outcomes[name].summary["log"]}
            for name in SECTION7_CONTROLLERS
        ],
        "torque_oscillation_reduction": oscillation_reduction,
        "paper_torque_oscillation_reduction": PAPER_TORQUE_OSCILLATION_REDUCTION,
        "findings": findings,
        "parameters": {name: outcome.summary["parameters"] for name, outcome in outcomes.items()},
    }


def _fmt(values: list[float] | None, spec: str = ".3e") -> str:
    return "-" if values is None else "  ".join(format(v, spec) for v in values)


def format_report(result: dict) -> str:
    """The readable form of :func:`section6` and :func:`section7` results (Section 7 on each drive)."""
    six = result["section6"]
    lines = ["Section 6, Table 1: RMS tracking error (rad), joint 1  joint 2, "
             f"{six['scenario']['rms_samples']} samples in [{six['scenario']['rms_start']:g}, "
             f"{six['scenario']['duration']:g}] s, dt = {six['scenario']['dt'] * 1e3:g} ms (RK4, control held)"]
    lines.append(f"  {'controller':<20} {'fdo-pin':<24} {'paper':<24}")
    for row in six["rows"]:
        lines.append(f"  {row['controller']:<20} {_fmt(row['rms']):<24} {_fmt(row['paper_rms']):<24}")
    for key, label in (("vs_fdo_pd", "FDO-PD"), ("vs_ndo_ntsmc", "NDO-NTSMC")):
        ours = "  ".join(f"{100 * v:.4f} %" for v in six["reductions"][key])
        paper = "  ".join(f"{100 * v:.2f} %" for v in six["paper_reductions"][key])
        lines.append(f"  reduction vs {label:<10} fdo-pin {ours:<22} paper {paper}")
    lines += [f"  - {finding}" for finding in six["findings"]]
    lines.append("  parameters:")
    for name, parameters in six["parameters"].items():
        shown = ", ".join(f"{k}={_compact(v)}" for k, v in parameters.items())
        lines.append(f"    {name}: {shown}")
    for key in ("section7", "section7_platform"):
        lines += ["", *_format_section7(result[key])]
    return "\n".join(lines)


def _format_section7(seven: dict) -> list[str]:
    drive = ", ".join(f"{k} = {v}" for k, v in seven["hardware"].items()) or "ideal"
    lines = [f"Section 7: {seven['robot']} ({', '.join(f'{k} locked at {v:g}' for k, v in seven['locked'].items())}), "
             f"5 N·m step for 0.5 s at t = 40 s, dt = {seven['scenario']['dt'] * 1e3:g} ms, drive: {drive}"]
    lines.append(f"  {'controller':<12} {'joint-2 error at 70 s (rad)':<30} {'paper':<8} {'torque HF RMS (N·m)':<24}")
    for row in seven["rows"]:
        lines.append(f"  {row['controller']:<12} {row['joint2_error_at_70s']:<30.3e} "
                     f"{row['paper_joint2_error_at_70s']:<8g} {_fmt(row['torque_hf_rms'], '.3g')}")
    reduction = "  ".join(f"{100 * v:.0f} %" for v in seven["torque_oscillation_reduction"])
    lines.append(f"  torque oscillation reduction FDO-NTSMC vs NTSMC: {reduction} "
                 f"(paper: {100 * seven['paper_torque_oscillation_reduction']:.0f} %)")
    lines += [f"  - {finding}" for finding in seven["findings"]]
    return lines


def _compact(values: list[float]) -> str:
    unique = sorted(set(values))
    if len(unique) == 1:
        return f"{unique[0]:g}"
    if len(values) > 6:
        return f"[{len(values)} values {min(values):g}..{max(values):g}]"
    return "[" + ", ".join(f"{v:g}" for v in values) + "]"
