"""``fdo-pin tune``: Optuna searches a controller's gains; every trial's runs are Dask tasks.

**Objective** of a gain set θ over the runs r = 1..M of the search seeds (the worst joint i of each run):

    J(θ) = p95_r( max_i max_{t ≥ 1 s} |e_i| ) + w · p95_r( max_i HF_i / τ_max,i )      (rad)

with HF the high-frequency torque RMS (:mod:`fdo_pin.sim.metrics`) and τ_max the effort limit, so the
second term is chatter relative to what the actuator can give; the weight w is in rad (default
:data:`CHATTER_WEIGHT_RAD` = 1 rad: chatter of 1 % of the effort limit costs as much as 10 mrad of
error). p95 is ``numpy.percentile(·, 95)``. A trial is **rejected** (never the best; told to the
sampler as :data:`REJECTED_OBJECTIVE`, worse than any real J) when any of its runs failed
(:mod:`fdo_pin.campaigns.work`: stopped, refused, not finite, diverged) or saturated more than
:data:`SATURATION_LIMIT` of its samples.

**Search space** (:func:`search_space`), from the model through the gains it is started from (the
defaults sized from the robot, then the sidecar's and the config's gains, :mod:`fdo_pin.control.gains`):
every parameter the controller exposes, one dimension per joint where it is per joint, except

* what is the plant's, not a gain: ``control_period`` (the scenario's dt), ``effort_limit``, and the
  declared friction fed forward (``friction_viscous``, ``friction_coulomb``);
* the fuzzy sets (``fuzzy_centres``, ``fuzzy_widths``): they follow the operating range by design
  (:func:`fdo_pin.control.fuzzy.default_sets`); tuning them to the random references would fit the sets
  to the draws, not to the arm;
* flags (a variant of the law, not a gain) and a non-negative gain that is 0 where the search starts
  (φ = 0 is sgn switching, δ = 0 the exact power: the law as printed, a structural choice).

A positive (or non-negative) gain d is searched log-uniformly in ``[d/10, 10 d]``, capped where the
observer's own stability rule bounds it (:data:`STABILITY_CAPS`, with h the control period: the FDO
refuses hσ ≥ 2 and is stable for every fuzzy state when h²η < 4 − 2hσ, so hσ ≤ 1 and h²η ≤ 1.9
keep it strictly stable everywhere (h²η ≤ 2 would touch the Jury boundary at hσ = 1, ‖ξ‖² = 1); the NDO refuses hL ≥ 2, and hL ≤ 1 is its dead-beat bound). An odd
exponent d is an odd integer in ``[d − 4, d + 4]`` (≥ 1). Every proposal is checked by the
controller's own rules (:meth:`fdo_pin.control.controllers.base.Controller.check`: e.g. 1 < p/q < 2 and
g/h > p/q); one they refuse is told to Optuna as failed without being run, and does not count as a trial.

**Procedure**: a local search from the starting gains, which is what "better than the defaults"
needs in 50–70 dimensions (a 7-joint FDO-NTSMC has 67) with a few hundred runs: Optuna's separable
CMA-ES (``CmaEsSampler(use_separable_cma=True)``, seeded), its mean started at the starting gains
and its step at :data:`SIGMA0` of each dimension's range (0.1 decade for a gain). TPE, tried first,
samples the whole box at random for its first trials; on Panda 41 of 50 trials were rejected and
none beat the defaults. Trial 0 is the starting gains (enqueued) and runs alone, so the best is
never worse than them on the search seeds; then the sampler proposes in lockstep batches of
``batch`` trials: ask ``batch``, run their ``batch × M`` runs at once on the cluster, tell the
results in trial order. The result does not depend on the cluster's size or timing: the same
command gives the same gains. The best gains are then run against the starting gains on
**held-out** seeds (from :data:`HELD_OUT_FIRST_SEED`, which no search seed reaches). A fixed
scenario (not ``random``) is the same run for every seed: each trial is then one run, and the
comparison is on that scenario.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np

from ..errors import FdoPinError
from .cluster import run_rows
from .work import FAILED, RunFamily

if TYPE_CHECKING:
    from ..control.parameters import ParameterLayout

CHATTER_WEIGHT_RAD = 1.0
SATURATION_LIMIT = 0.1  # a run whose commands exceed the limits in more than 10 % of its samples rejects its trial
HELD_OUT_FIRST_SEED = 1_000_000
SEARCH_DECADES = 1.0  # log-uniform over [d / 10, 10 d]
ODD_REACH = 4  # an odd exponent d is searched over the odd integers in [d − 4, d + 4]
SIGMA0 = 0.05  # CMA-ES's initial step, as a fraction of each dimension's (normalized) range
REJECTED_OBJECTIVE = 1e6  # rad: what a rejected trial is told to the sampler (worse than any real J)
FIXED_PARAMETERS = ("control_period", "effort_limit", "friction_viscous", "friction_coulomb", "fuzzy_centres",
                    "fuzzy_widths")
STABILITY_CAPS = {"sigma": (1.0, 1), "eta": (1.9, 2), "ndo_gain": (1.0, 1)}  # name -> (c, k): value ≤ c / h^k
MAX_INVALID_PER_TRIAL = 200  # proposals the controller refuses before the search gives up


@dataclass(frozen=True)
class Dimension:
    """One searched number: entry ``index`` of parameter ``parameter``, in ``[low, high]``:
    log-uniform, or for an ``odd`` exponent the odd integers there."""

    name: str  # Optuna's name: "k[2]", or "c" for a one-value parameter
    parameter: str
    index: int
    start: float  # where the search starts (trial 0)
    low: float
    high: float
    odd: bool = False

    def suggest(self, trial) -> float:
        """Optuna's value for this dimension in ``trial``."""
        if self.odd:
            return float(trial.suggest_int(self.name, int(self.low), int(self.high), step=2))
        return trial.suggest_float(self.name, self.low, self.high, log=True)

    def optuna_value(self) -> float | int:
        """The starting value as Optuna takes it (an int for an exponent)."""
        return int(self.start) if self.odd else self.start


def search_space(controller, start: Mapping[str, np.ndarray]) -> tuple[Dimension, ...]:
    """The dimensions of the search around the checked values ``start`` (module docstring)."""
    period = float(start["control_period"][0])
    dimensions = []
    for parameter in controller.layout.parameters:
        if parameter.name in FIXED_PARAMETERS or parameter.constraint in ("flag", "any", "limit"):
            continue
        values = np.asarray(start[parameter.name], dtype=float)
        for index, value in enumerate(values):
            name = f"{parameter.name}[{index}]" if values.size > 1 else parameter.name
            if parameter.constraint == "odd":
                dimensions.append(Dimension(name, parameter.name, index, value, max(int(value) - ODD_REACH, 1),
                                            int(value) + ODD_REACH, odd=True))
                continue
            if value == 0:  # a structural zero (sgn, the exact power): left as it is
                continue
            high = value * 10**SEARCH_DECADES
            if parameter.name in STABILITY_CAPS:
                factor, power = STABILITY_CAPS[parameter.name]
                high = max(min(high, factor / period**power), value)
            dimensions.append(Dimension(name, parameter.name, index, value, value / 10**SEARCH_DECADES, high))
    return tuple(dimensions)


def propose(trial, space: Sequence[Dimension], start: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The gains of ``trial``: ``start`` with every dimension set to Optuna's suggestion."""
    values = {name: np.array(array, dtype=float) for name, array in start.items()}
    for dimension in space:
        values[dimension.parameter][dimension.index] = dimension.suggest(trial)
    return values


def gain_table(values: Mapping[str, np.ndarray], layout: ParameterLayout) -> dict[str, list[float] | float]:
    """Every gain but the control period (which the scenario sets), as TOML-ready numbers: a
    one-value parameter as a number, a parameter of ``layout`` whose constraint is ``odd`` (an odd
    exponent) as integers."""
    odd = {parameter.name for parameter in layout.parameters if parameter.constraint == "odd"}
    table = {}
    for name, array in values.items():
        if name == "control_period":
            continue
        numbers = [int(v) if name in odd else float(v) for v in np.asarray(array).reshape(-1)]
        table[name] = numbers[0] if len(numbers) == 1 else numbers
    return table


@dataclass(frozen=True)
class Evaluation:
    """A gain set on a set of runs: J and its two terms (p95 over the runs that did not fail), the
    failures, the largest saturated fraction, and why it is rejected (None if it is not)."""

    objective: float
    error_p95: float  # rad
    chatter_p95: float  # HF RMS / effort limit
    runs: int
    failed: int
    saturated_max: float
    rejected: str | None

    @staticmethod
    def of(rows: Sequence[Mapping], weight: float) -> Evaluation:
        """J = p95 max|e| after 1 s + ``weight`` × p95 chatter over ``rows`` (module docstring)."""
        good = [row for row in rows if row["status"] != FAILED]
        failed = [row for row in rows if row["status"] == FAILED]
        error = float(np.percentile([r["max_abs_error_after_1s"] for r in good], 95)) if good else math.nan
        chatter = float(np.percentile([r["chatter"] for r in good], 95)) if good else math.nan
        saturated = max((r["saturated_fraction"] for r in good), default=math.nan)
        rejected = None
        if failed:
            first = min(failed, key=lambda row: row["seed"])
            rejected = f"{len(failed)} of {len(rows)} runs failed (seed {first['seed']}: {first['message']})"
        elif saturated > SATURATION_LIMIT:
            rejected = f"saturates: {saturated:.1%} of the samples of a run > {SATURATION_LIMIT:.0%}"
        return Evaluation(error + weight * chatter, error, chatter, len(rows), len(failed), saturated, rejected)


@dataclass
class SearchResult:
    """What the search found: the best gains and their J, trial 0's J, and the trial counts."""

    best_values: dict[str, np.ndarray] | None
    best_trial: int | None
    best: Evaluation | None
    start: Evaluation | None
    completed: int = 0
    rejected: int = 0
    invalid: int = 0
    stopped: str | None = None  # why the search ended early (run_rows' reason), or None


def search(client, family: RunFamily, controller, start: Mapping[str, np.ndarray], space: Sequence[Dimension],
           trials: int, seeds: Sequence[int], weight: float, batch: int, sampler_seed: int) -> SearchResult:
    """``trials`` trials in lockstep batches of ``batch`` (module docstring), each run on ``seeds``."""
    import optuna
    from optuna.trial import TrialState

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    start_point = {dimension.name: dimension.optuna_value() for dimension in space}
    with warnings.catch_warnings():  # x0 and sigma0: deprecated in Optuna 4.9, there until 6 (pyproject: < 6)
        warnings.simplefilter("ignore", FutureWarning)
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)  # use_separable_cma
        sampler = optuna.samplers.CmaEsSampler(x0=start_point, sigma0=SIGMA0, seed=sampler_seed, n_startup_trials=1,
                                               use_separable_cma=True, warn_independent_sampling=False)
    study = optuna.create_study(direction="minimize", sampler=sampler)
    study.enqueue_trial(start_point)
    result = SearchResult(None, None, None, None)
    asked = 0
    while asked < trials and result.stopped is None:
        proposals = []
        size = 1 if asked == 0 else min(batch, trials - asked)  # the start runs alone
        while len(proposals) < size:
            trial = study.ask()
            values = propose(trial, space, start)
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    controller.check(values, f"trial {trial.number}")
            except FdoPinError as refused:
                study.tell(trial, state=TrialState.FAIL)
                result.invalid += 1
                if result.invalid > MAX_INVALID_PER_TRIAL * trials:
                    raise FdoPinError("tune", f"the controller refused {result.invalid} proposals ({refused.problem})")
                continue
            overrides = {family.spec.controller: gain_table(values, controller.layout)}
            proposals.append((trial, values, replace(family, spec=replace(family.spec, overrides=overrides))))
            asked += 1
        tasks = [(trial_family, seed) for _, _, trial_family in proposals for seed in seeds]
        rows: list[list[dict]] = [[] for _ in proposals]
        label = f"trials {proposals[0][0].number}-{proposals[-1][0].number}"
        result.stopped = run_rows(client, tasks, lambda task, row: rows[task // len(seeds)].append(row), label)
        if result.stopped is not None:
            for trial, _, _ in proposals:
                study.tell(trial, state=TrialState.FAIL)
            break
        for (trial, values, _), trial_rows in zip(proposals, rows):
            evaluation = Evaluation.of(trial_rows, weight)
            if result.start is None:  # the first trial run is the enqueued start
                result.start = evaluation
            if evaluation.rejected:
                study.tell(trial, REJECTED_OBJECTIVE)
                result.rejected += 1
                continue
            study.tell(trial, evaluation.objective)
            result.completed += 1
            if result.best is None or evaluation.objective < result.best.objective:
                result.best, result.best_values, result.best_trial = evaluation, values, trial.number
    return result


def held_out(client, family: RunFamily, layout: ParameterLayout, tuned: Mapping[str, np.ndarray],
             seeds: Sequence[int], weight: float) -> tuple[Evaluation, Evaluation, str | None]:
    """The starting gains (``family`` as given) and the ``tuned`` gains (of the controller's ``layout``)
    on ``seeds``, run together: ``(start, tuned, why it stopped early or None)``."""
    tuned_spec = replace(family.spec, overrides={family.spec.controller: gain_table(tuned, layout)})
    families = (family, replace(family, spec=tuned_spec))
    rows: list[list[dict]] = [[], []]
    tasks = [(one, seed) for one in families for seed in seeds]
    stopped = run_rows(client, tasks, lambda task, row: rows[task // len(seeds)].append(row), "held-out")
    return Evaluation.of(rows[0], weight), Evaluation.of(rows[1], weight), stopped


def _toml_number(value: float | int) -> str:
    if isinstance(value, int):
        return str(value)
    return "inf" if value == math.inf else repr(float(value))  # repr: the shortest text that reads back exactly


def tuned_toml(controller_name: str, layout: ParameterLayout, values: Mapping[str, np.ndarray],
               comments: Sequence[str]) -> str:
    """A ``--config`` file whose ``[controller.<name>]`` table holds every gain of ``values`` (of the
    controller's ``layout``) but the control period (:func:`gain_table`), after ``comments`` (one
    ``#`` line each): ``sim``, ``check``, ``sweep``, ``tune`` and ``codegen`` read it and get exactly
    these gains."""
    lines = [f"# {line}" for line in comments] + ["", f"[controller.{controller_name}]"]
    for name, value in gain_table(values, layout).items():
        text = "[" + ", ".join(map(_toml_number, value)) + "]" if isinstance(value, list) else _toml_number(value)
        lines.append(f"{name} = {text}")
    return "\n".join(lines) + "\n"


def changed_gains(space: Sequence[Dimension], start: Mapping[str, np.ndarray],
                  tuned: Mapping[str, np.ndarray]) -> dict[str, dict[str, list[float]]]:
    """``parameter -> {start, tuned}`` for every searched parameter."""
    names = dict.fromkeys(dimension.parameter for dimension in space)
    return {name: {"start": np.asarray(start[name]).tolist(), "tuned": np.asarray(tuned[name]).tolist()}
            for name in names}


def _format_values(values: list[float]) -> str:
    return "[" + ", ".join(f"{v:.4g}" for v in values) + "]" if len(values) > 1 else f"{values[0]:.4g}"


def format_tune(document: Mapping) -> str:
    """The readable report of a ``tune`` document: the search, the held-out comparison, the gains."""
    objective, trials, best = document["objective"], document["trials"], document["best"]
    seeds = objective["search_seeds"]
    lines = [
        f"tune {document['controller']} on {document['robot']} (scenario {document['scenario']}): "
        f"{trials['requested']} trials × {objective['runs_per_trial']} runs (seeds {seeds[0]}..{seeds[-1]}), "
        f"{document['workers']} workers, {document['wall_time_s']:.1f} s",
        f"  J = p95 worst-joint max |e| after 1 s + {objective['chatter_weight']:g} rad × p95 max_i HF RMS_i / "
        f"effort limit_i; a trial with a failed run or > {objective['saturation_limit']:.0%} saturation is rejected",
        f"  trials: {trials['completed']} completed, {trials['rejected']} rejected, "
        f"{trials['invalid']} proposals refused by the controller's rules (not run)",
    ]
    if document["stopped"]:
        done = trials["completed"] + trials["rejected"]
        lines.append(f"  INCOMPLETE ({document['stopped']}): {done} of {trials['requested']} trials ran"
                     + ("" if document["held_out"] else "; the held-out comparison was not run to its end"))
    start = document["start"]
    if start is None:
        lines.append("  stopped before the first trial finished: nothing written")
        return "\n".join(lines)
    lines.append(f"  starting gains (trial 0): J = {start['objective']:.4g}"
                 + (f" — rejected: {start['rejected']}" if start["rejected"] else ""))
    if best is None:
        lines.append("  no trial passed: nothing written")
        return "\n".join(lines)
    wrote = f"; wrote {document['output']}" if document["output"] else "; not written"
    lines.append(f"  best: trial {best['trial']}, J = {best['evaluation']['objective']:.4g}{wrote}"
                 + (" (incomplete: its partial name)" if document["stopped"] else ""))
    held = document["held_out"]
    if held is not None:
        first, last = held["seeds"][0], held["seeds"][-1]
        lines.append(f"held-out: seeds {first}..{last} ({len(held['seeds'])} runs each, none seen by the search)"
                     if document["scenario"] == "random" else
                     f"held-out: scenario {document['scenario']} is the same run for every seed; compared on it")
        rows = (("J", "objective", ".4g"), ("p95 max |e| after 1 s (rad)", "error_p95", ".4g"),
                ("p95 chatter (HF RMS / effort limit)", "chatter_p95", ".4g"), ("failed runs", "failed", "d"),
                ("max saturated fraction", "saturated_max", ".4f"))
        lines.append(f"  {'':<38}{'start':>14}{'tuned':>14}")
        for label, key, spec in rows:
            lines.append(f"  {label:<38}{format(held['start'][key], spec):>14}{format(held['tuned'][key], spec):>14}")
        for which in ("start", "tuned"):
            if held[which]["rejected"]:
                lines.append(f"  {which}: {held[which]['rejected']}")
        lines.append(f"  tuned gains {'BEAT' if held['tuned_better'] else 'do NOT beat'} the starting gains "
                     "on the held-out seeds by J")
    lines.append("gains (start -> tuned):")
    for name, pair in document["gains"].items():
        lines.append(f"  {name:<18} {_format_values(pair['start'])} -> {_format_values(pair['tuned'])}")
    return "\n".join(lines)
