"""The ``sweep`` and ``tune`` subcommands: input validated here, once, before any cluster starts.

``fdo_pin.cli`` adds them with :func:`add_commands`, handing over its own target and plant options so
that every subcommand spells them the same way. Exit status: 0 done; 1 a sweep with a run not held
(failed, or beyond the tolerance), a search in which no trial passed, a result that could not be
written, or a scheduler lost mid-campaign; 2 bad input (nothing run, nothing written); 130 Ctrl-C
or SIGTERM. A campaign that stops early keeps what finished under the result's partial name,
``NAME.partial.EXT`` (:mod:`fdo_pin.campaigns.results`: the rows so far, the best gains so far), and
says so; the path asked for appears only when the campaign is complete.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from dataclasses import asdict
from pathlib import Path

from ..errors import FdoPinError, OutputError
from ..output import EXIT_FAILED, EXIT_OK, emit

EXIT_INTERRUPTED = 130
MAX_SEED = 2**63 - 1  # a row's seed is an int64 (the Parquet column, numpy's integers)
MAX_SAMPLER_SEED = 2**32 - 1  # what Optuna's CMA-ES sampler takes (numpy's RandomState)
# An Optuna trial kept in the study's memory: 22 kB measured (psutil RSS, optuna 4, 3000 trials of 67
# parameters, a 7-joint FDO-NTSMC's), doubled for the CMA-ES sampler's own state
TRIAL_BYTES = 48 * 2**10


def _integer_at_least(minimum: int, maximum: int | None = None):
    """An argparse type: an integer ≥ ``minimum`` (and ≤ ``maximum``)."""
    kind = "a positive integer" if minimum == 1 else f"an integer ≥ {minimum}"
    if maximum is not None:
        kind = f"an integer in [{minimum}, {maximum}]"

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {kind}, got {text!r}") from None
        if value < minimum or (maximum is not None and value > maximum):
            raise argparse.ArgumentTypeError(f"expected {kind}, got {value}")
        return value

    return parse


_positive_int = _integer_at_least(1)


def _tolerance(text: str) -> float:
    """An argparse type: a tolerance in rad, finite and > 0."""
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"expected a positive number of rad, got {text!r}")
    return value


def _campaign(args: argparse.Namespace, controllers: list[str], scenario: str):
    """``(robot, families, start runs, dt)``: the robot loaded, one
    :class:`~fdo_pin.campaigns.work.RunFamily` and its run spec resolved at the runs' period (the
    controller and its checked starting gains, :func:`fdo_pin.sim.runspec.resolve_run`) per controller
    (in the order of ``controllers``), the plant chosen, the control period of the runs, and the
    config's gains, operating range and scenario settings checked against every controller here,
    with the size of a run (:func:`fdo_pin.config.check_run_size`), so that a bad input is one line
    (exit 2) and not N failed runs."""
    from ..config import check_run_size, load_config
    from ..control.controllers import controller_spec
    from ..deploy.compile import check_backend
    from ..model.robot import load_robot
    from ..sim.drive import resolve
    from ..sim.runspec import RobotSource, RunSpec, resolve_run
    from ..sim.scenarios import require_scenario
    from ..sim.simulate import choose_plant, plant_friction_scheme
    from .work import RunFamily, build_scenario

    for name in controllers:
        controller_spec(name)
    require_scenario(scenario)
    check_backend(args.backend)
    plant, note = choose_plant(args.plant)
    if note:
        print(f"fdo-pin: {note}", file=sys.stderr)
    config = load_config(args.config)
    robot = load_robot(args.target, lock=dict(args.lock), chain=args.chain)
    source = RobotSource.of(args.target, robot, dict(args.lock), args.chain)
    label = str(config.path or "config")
    families, starts = [], []
    for name in controllers:
        family = RunFamily(RunSpec(source, name, dict(config.controller), label, config.range_for(robot),
                                   config.hardware_for(robot), plant, args.backend, args.rule_base),
                           scenario, dict(config.scenario))
        run = build_scenario(family, robot, 0)
        check_run_size(robot, run, label, plant_friction_scheme(plant))
        resolve(run.hardware, robot, run.dt, 1, 0)  # a drive that does not fit the arm or the period: refused now
        starts.append(resolve_run(family.spec, run.dt))
        families.append(family)
    return robot, families, starts, run.dt


def _check_campaign_size(runs_in_memory: float, what: str, source: str, workers: int | None,
                         scheduler: str | None, trials: int = 0) -> None:
    """Refuse a campaign that cannot fit in memory, before anything starts: ``runs_in_memory``
    tasks and rows at once (:data:`~fdo_pin.campaigns.cluster.RUN_BYTES` each), ``trials`` Optuna
    trials, and the embedded cluster's worker processes."""
    from .cluster import RUN_BYTES, WORKER_BYTES, check_memory

    local_workers = 0 if scheduler is not None else (workers or os.cpu_count() or 1)
    if local_workers:
        check_memory(local_workers * WORKER_BYTES, f"{local_workers} worker processes", "--workers")
    check_memory(runs_in_memory * RUN_BYTES + trials * TRIAL_BYTES + local_workers * WORKER_BYTES, what, source)


def _say(problems: list[str]) -> None:
    for problem in problems:
        print(f"fdo-pin: {problem}", file=sys.stderr)


def _stop_status(stopped: str | None, scheduler: str | None) -> int | None:
    """The exit status of a campaign that stopped early (said in one line for a scheduler's
    problem), or None when it did not."""
    from .cluster import INTERRUPTED

    if stopped is None:
        return None
    if stopped == INTERRUPTED:
        return EXIT_INTERRUPTED
    print(f"fdo-pin: {scheduler or 'local cluster'}: {stopped}; the campaign stopped there", file=sys.stderr)
    return EXIT_FAILED


def command_sweep(args: argparse.Namespace) -> int:
    """N random runs per controller on Dask; the statistics of each figure, every run not held."""
    from ..sim.metrics import tracking_tolerance
    from .cluster import check_cluster_options, dask_client, interruptible, worker_count
    from .sweep import (
        RowWriter,
        check_out_path,
        check_plot_folder,
        format_sweep,
        missed_any,
        sweep,
        sweep_document,
        write_plots,
    )

    check_cluster_options(args.scheduler, args.workers)
    check_out_path(args.out)
    if args.png is not None:
        check_plot_folder(args.png)
    if args.first_seed + args.runs - 1 > MAX_SEED:
        raise FdoPinError("--first-seed", f"seeds {args.first_seed}..{args.first_seed + args.runs - 1} go past "
                                          f"{MAX_SEED} (2^63 - 1, the largest seed a row holds)")
    controllers = list(dict.fromkeys(args.controller or ["fdo-ntsmc"]))
    _check_campaign_size(args.runs * len(controllers), f"{args.runs} runs × {len(controllers)} controller(s)",
                         "--runs", args.workers, args.scheduler)
    robot, families, _, dt = _campaign(args, controllers, "random")
    tolerance = args.tolerance if args.tolerance is not None else tracking_tolerance(dt)
    seeds = range(args.first_seed, args.first_seed + args.runs)
    problems: list[str] = []
    with interruptible(), dask_client(args.scheduler, args.workers) as client:  # connected before --out is created
        workers = worker_count(client)
        writer = RowWriter(args.out) if args.out is not None else None
        try:
            rows, stopped, wall = sweep(client, families, seeds, writer)
        except BaseException:
            if writer is not None and writer.abandon():
                print(f"fdo-pin: note: removed {writer.partial} (the sweep stopped before its first row)",
                      file=sys.stderr)
            raise
    out = None
    if writer is not None:
        try:
            out = writer.finish(stopped is None)
        except OutputError as error:  # --out appeared meanwhile: the rows stay at the partial name
            problems.append(str(error))
            out = writer.partial
        if writer.problem:
            problems.append(f"{writer.partial}: {writer.problem}")
    document = sweep_document(robot.name, families, seeds, rows, stopped, wall, workers, out, args.scheduler,
                              tolerance)
    if args.png is not None and rows:
        written, plot_problems = write_plots(rows, controllers, robot.name, args.png, stopped is None)
        for path in written:
            print(f"wrote {path}", file=sys.stderr)
        problems += plot_problems
    emit(args.json, document, lambda: format_sweep(document))
    _say(problems)
    status = _stop_status(stopped, args.scheduler)
    if status is not None:
        return status
    return EXIT_FAILED if problems or missed_any(document) else EXIT_OK


def command_tune(args: argparse.Namespace) -> int:
    """Search the controller's gains with Optuna on Dask; write the best; compare on held-out seeds."""
    from .cluster import check_cluster_options, dask_client, interruptible, worker_count
    from .results import check_new_file, write_text_result
    from .tune import (
        HELD_OUT_FIRST_SEED,
        SATURATION_LIMIT,
        changed_gains,
        format_tune,
        held_out,
        search,
        search_space,
        tuned_toml,
    )

    check_cluster_options(args.scheduler, args.workers)
    check_new_file(args.output)
    if not (math.isfinite(args.chatter_weight) and args.chatter_weight >= 0):
        raise FdoPinError("--chatter-weight", f"must be a finite number ≥ 0 (rad), got {args.chatter_weight!r}")
    if args.runs_per_trial > HELD_OUT_FIRST_SEED:
        raise FdoPinError("--runs-per-trial", f"at most {HELD_OUT_FIRST_SEED} (the held-out seeds start there)")
    fixed = args.scenario != "random"  # every seed is the same run
    runs_per_trial, held_runs = (1, 1) if fixed else (args.runs_per_trial, args.held_out)
    _check_campaign_size(args.batch * runs_per_trial, f"{args.batch} trials × {runs_per_trial} runs at once",
                         "--runs-per-trial", args.workers, args.scheduler)
    _check_campaign_size(2 * held_runs, f"2 × {held_runs} held-out runs", "--held-out", args.workers, args.scheduler)
    _check_campaign_size(0, f"{args.trials} trials", "--trials", args.workers, args.scheduler, trials=args.trials)
    robot, (family,), (resolved,), _ = _campaign(args, [args.controller], args.scenario)
    controller, start = resolved.controller, resolved.values
    space = search_space(controller, start)
    seeds = list(range(runs_per_trial))
    held_seeds = [0] if fixed else list(range(HELD_OUT_FIRST_SEED, HELD_OUT_FIRST_SEED + args.held_out))
    started = time.perf_counter()
    held, stopped = None, None
    with interruptible(), dask_client(args.scheduler, args.workers) as client:
        workers = worker_count(client)
        result = search(client, family, controller, start, space, args.trials, seeds, args.chatter_weight,
                        args.batch, args.seed)
        stopped = result.stopped
        if result.best is not None and stopped is None:
            start_eval, tuned_eval, stopped = held_out(client, family, controller.layout, result.best_values,
                                                       held_seeds, args.chatter_weight)
            if stopped is None:
                better = tuned_eval.rejected is None and (start_eval.rejected is not None
                                                          or tuned_eval.objective < start_eval.objective)
                held = {"seeds": held_seeds, "start": asdict(start_eval), "tuned": asdict(tuned_eval),
                        "tuned_better": better}
    problems: list[str] = []
    output = None
    if result.best is not None:
        tried = result.completed + result.rejected
        ran = (f"best of {args.trials} trials" if result.stopped is None
               else f"INCOMPLETE: the search stopped after {tried} of {args.trials} trials ({stopped}); best of those")
        comments = [f"fdo-pin tune: {args.controller} on {robot.name}, scenario {args.scenario}, {ran} "
                    f"(trial {result.best_trial}, J = {result.best.objective:.6g}; "
                    f"starting gains J = {result.start.objective:.6g})",
                    f"J = p95 over seeds {seeds[0]}..{seeds[-1]} of the worst-joint max |e| after 1 s (rad) + "
                    f"{args.chatter_weight:g} rad x p95 of max_i HF torque RMS_i / effort limit_i",
                    *([] if stopped is None else [f"INCOMPLETE: the held-out comparison was not run to its end "
                                                  f"({stopped}): these gains are unchecked on unseen seeds"]),
                    "every gain but the control period; use with --config (sim, check, sweep, tune, codegen)"]
        text = tuned_toml(args.controller, controller.layout, result.best_values, comments)
        try:
            output = write_text_result(args.output, text, stopped is None)
        except OutputError as error:
            problems.append(str(error))
            if "appeared while" in error.problem:
                from .results import partial_path

                output = partial_path(args.output)
    document = {
        "robot": robot.name, "controller": args.controller, "scenario": args.scenario,
        "objective": {"chatter_weight": args.chatter_weight, "runs_per_trial": len(seeds), "search_seeds": seeds,
                      "saturation_limit": SATURATION_LIMIT},
        "trials": {"requested": args.trials, "completed": result.completed, "rejected": result.rejected,
                   "invalid": result.invalid},
        "start": None if result.start is None else asdict(result.start),
        "best": None if result.best is None else {"trial": result.best_trial, "evaluation": asdict(result.best)},
        "output": None if output is None else str(output), "workers": workers,
        "wall_time_s": time.perf_counter() - started, "interrupted": stopped is not None, "stopped": stopped,
        "held_out": held,
        "gains": {} if result.best is None else changed_gains(space, start, result.best_values),
    }
    emit(args.json, document, lambda: format_tune(document))
    _say(problems)
    status = _stop_status(stopped, args.scheduler)
    if status is not None:
        return status
    return EXIT_OK if result.best is not None and not problems else EXIT_FAILED


def _add_cluster_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", type=Path, default=None, metavar="FILE.toml",
                        help="[controller] gains, [operating_range], [scenario] settings (e.g. duration)")
    parser.add_argument("--scheduler", default=None, metavar="tcp://HOST:PORT",
                        help="run on this Dask scheduler's workers (default: an embedded local cluster)")
    parser.add_argument("--workers", type=_positive_int, default=None, metavar="N",
                        help="worker processes of the embedded cluster (default: one per core)")


def add_commands(commands, add_target, add_plant_options) -> None:
    """Add ``sweep`` and ``tune`` to the subcommands ``commands``; ``add_target`` and
    ``add_plant_options`` are the CLI's own (target, --lock, --chain; --plant, --backend,
    --rule-base, --json)."""
    sweep = commands.add_parser("sweep", help="Monte-Carlo robustness sweep on Dask: N random runs per controller")
    add_target(sweep)
    sweep.add_argument("--runs", type=_positive_int, default=100, metavar="N", help="random runs per controller")
    sweep.add_argument("--first-seed", type=_integer_at_least(0, MAX_SEED), default=0, metavar="S",
                       help="seeds S .. S+N-1 (default 0)")
    sweep.add_argument("--tolerance", type=_tolerance, default=None, metavar="RAD",
                       help="a run is held when its worst-joint max |e| after 1 s is within this (default: the "
                            "check battery's, 5e-3 rad x (control period / 1 ms)^2); exit 1 when one is not")
    _add_cluster_options(sweep)
    sweep.add_argument("--controller", action="append", default=None, metavar="NAME",
                       help="controller to sweep (repeatable; default fdo-ntsmc), side by side on the same seeds")
    sweep.add_argument("--out", type=Path, default=None, metavar="FILE.parquet|FILE.csv",
                       help="one row per run (seed, what was drawn, figures); never overwritten")
    sweep.add_argument("--png", type=Path, default=None, metavar="DIR",
                       help="plot the distributions into DIR (the plot extra)")
    add_plant_options(sweep)
    sweep.set_defaults(run=command_sweep)

    tune = commands.add_parser("tune", help="search a controller's gains with Optuna on Dask")
    add_target(tune)
    _add_cluster_options(tune)
    tune.add_argument("--controller", default="fdo-ntsmc", metavar="NAME", help="controller (default fdo-ntsmc)")
    tune.add_argument("-o", "--output", type=Path, required=True, metavar="TUNED.toml",
                      help="write the best gains here as [controller.<name>] (never overwritten)")
    tune.add_argument("--trials", type=_positive_int, default=50, metavar="N", help="trials run (default 50)")
    tune.add_argument("--runs-per-trial", type=_positive_int, default=8, metavar="M",
                      help="random runs per trial, seeds 0..M-1 (default 8)")
    tune.add_argument("--held-out", type=_positive_int, default=20, metavar="H",
                      help="held-out seeds for the final comparison (default 20, from 1000000)")
    tune.add_argument("--chatter-weight", type=float, default=1.0, metavar="W",
                      help="rad per unit of HF torque RMS / effort limit in the objective (default 1)")
    tune.add_argument("--scenario", default="random", help="random (default) or a fixed scenario, e.g. section7")
    tune.add_argument("--batch", type=_positive_int, default=4, metavar="B",
                      help="trials asked and run together (default 4); the result depends on B, not on the cluster")
    tune.add_argument("--seed", type=_integer_at_least(0, MAX_SAMPLER_SEED), default=0, metavar="S",
                      help="the sampler's seed (default 0)")
    add_plant_options(tune)
    tune.set_defaults(run=command_tune)
