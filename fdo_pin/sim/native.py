"""The native plant: a whole closed-loop run in compiled C, one call per segment of simulated time.

One shared library per (robot, controller) holds the generated controller step, the generated
true-model dynamics and the loop (``native_loop.c``: measure, check, step, record, integrate). It is
cached like the controller's library (:func:`fdo_pin.deploy.compile.cached_library`), keyed on everything it
is built from, and loaded once per process (:func:`native_library`).

The true model is the nominal tree with its mismatch as *inputs* (``Mismatch.parameters``), so any
payload, inertia scale or armature scale (0 on a flexible joint, whose rotor inertia is on the
rotor side: :func:`fdo_pin.sim.plant.link_side`) runs without a rebuild: body i's spatial inertia
``(m, h, I)`` is multiplied by ``s_i``, a point mass ``m_p`` sits at the last body's centre of mass
``c`` (``(m_p, m_p c, −m_p [c]×²)``), and the armature is ``a_i × r_i``. Scaling whole inertias by a
symbolic scalar keeps every snapped constant of the transcription (:mod:`fdo_pin.model.dynamics`), so the
expression stays as small as the nominal one plus 13 products per body. Friction, external torques,
reference, noise and controller gains are arrays passed at each call, and so is the drive
(:class:`fdo_pin.sim.drive.DriveInputs`: the C loop runs the arithmetic of :mod:`fdo_pin.sim.drive`
and integrates the flexible joints' rotors with the links, as :class:`fdo_pin.sim.plant.PinocchioPlant`
does).

:class:`NativeRun` fills caller-owned arrays (:class:`fdo_pin.sim.plant.Trace`) segment by segment;
:func:`fdo_pin.sim.simulate.simulate` (``plant="native"``) drives it and feeds the sinks, and
:func:`fdo_pin.experiment.run` wraps that as ``(robot, controller, scenario) -> record``.
"""

from __future__ import annotations

import ctypes
import functools
import weakref
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import numpy as np

from ..control.controllers import Controller
from ..deploy.codegen import (
    c_identifier,
    controller_prefix,
    describe_generated,
    generate_controller,
    write_casadi,
)
from ..deploy.compile import cache_key, cached_library, find_compiler
from ..errors import FdoPinError
from ..model.catalog import package_data_dir
from ..model.dynamics import (
    FORWARD_DYNAMICS_METHODS,
    TreeModel,
    crba,
    factor_pattern,
    rnea,
    tree_apply,
    tree_factor,
    tree_solve,
)
from ..model.robot import Robot
from ..model.spatial import SX, Inertia
from .drive import Drive
from .plant import FRICTION_SCHEMES, SOLVER_CONSTANTS, RunInputs, Trace

LOOP_SOURCE = package_data_dir("fdo_pin.codegen_templates") / "native_loop.c"  # the top-level codegen/ folder
FAULT_MEASUREMENT, FAULT_STEP, FAULT_TORQUE, FAULT_FRICTION = 1, 2, 3, 4


def true_tree(tree: TreeModel, plant: SX) -> TreeModel:
    """``tree`` with its inertias and armature functions of ``plant = [s (n), m_p, r (n)]``."""
    n = tree.dof
    scale, payload, armature_scale = plant[:n], plant[n], plant[n + 1 :]
    inertias = []
    for i, joint in enumerate(tree.joints):
        nominal = Inertia.from_com(joint.mass, joint.com, joint.inertia_at_com)
        inertias.append(Inertia(nominal.m * scale[i], nominal.h * scale[i], nominal.I * scale[i]))
    last = tree.joints[-1]
    c = np.asarray(last.com, dtype=float)
    skew_c = np.array([[0, -c[2], c[1]], [c[2], 0, -c[0]], [-c[1], c[0], 0]])
    point = Inertia(payload, payload * ca.DM(c), payload * ca.DM(-skew_c @ skew_c))
    inertias[-1] = inertias[-1] + point
    armature = ca.vertcat(*[joint.armature * armature_scale[i] for i, joint in enumerate(tree.joints)])
    return tree.with_bodies(inertias, armature)


def with_trigonometry(function: ca.Function) -> ca.Function:
    """``function(q, ...)`` as ``function(q, trig, ...)`` with ``trig = (cos q, sin q)`` (2n) an input.

    Every ``sin q_i`` and ``cos q_i`` of the expression is read from ``trig`` instead (q stays an input
    for what uses it otherwise: a prismatic joint's translation), so the loop computes them once per
    configuration for every Function it evaluates there. Same expression graph, operation for operation.
    """
    q = function.sx_in(0)
    n = q.numel()
    trig = SX.sym("trig", 2 * n)
    inputs = [q, trig, *[function.sx_in(i) for i in range(1, function.n_in())]]
    symbols = [q, *inputs[2:]]
    outputs = [SX.zeros(function.sparsity_out(i)) for i in range(function.n_out())]
    work: dict[int, SX] = {}
    angle: dict[int, int] = {}  # work slot -> i while it holds q_i
    for k in range(function.n_instructions()):
        op, args, (slot, *rest) = (function.instruction_id(k), function.instruction_input(k),
                                   function.instruction_output(k))
        if op == ca.OP_INPUT:
            work[slot] = symbols[args[0]].nz[args[1]]
        elif op == ca.OP_OUTPUT:
            outputs[slot].nz[rest[0]] = work[args[0]]
        elif op == ca.OP_CONST:
            work[slot] = SX(function.instruction_constant(k))
        elif op in (ca.OP_COS, ca.OP_SIN) and args[0] in angle:
            work[slot] = trig[angle[args[0]] + (n if op == ca.OP_SIN else 0)]
        elif len(args) == 1:
            work[slot] = SX.unary(op, work[args[0]])
        else:
            work[slot] = SX.binary(op, work[args[0]], work[args[1]])
        if op == ca.OP_INPUT and args[0] == 0:
            angle[slot] = args[1]
        elif op != ca.OP_OUTPUT:
            angle.pop(slot, None)
    names = function.name_in()
    return ca.Function(function.name(), inputs, outputs, [names[0], "trig", *names[1:]], function.name_out())


def plant_functions(robot: Robot, prefix: str) -> tuple[ca.Function, ...]:
    """The native plant's CasADi Functions (``plant`` = ``Mismatch.parameters``, ``trig = (cos q, sin q)``,
    which the loop computes once per configuration: :func:`with_trigonometry`):

    * ``<prefix>_M(q, trig, plant)``: the true joint-space inertia with armature (kg·m²);
    * ``<prefix>_ddq(q, trig, v, tau, plant, M)``: the true ``q̈ = M⁻¹(τ − C q̇ − G)`` (rad/s²) given
      ``M = <prefix>_M(q, trig, plant)``, which the loop has at every configuration it evaluates q̈ at
      (the implicit friction solve needs it there): Newton–Euler for ``C q̇ + G`` and the tree's
      ``Lᵀ D L`` (:func:`fdo_pin.model.dynamics.tree_solve`), no second pass over the inertias;
    * ``<prefix>_forward(q, trig, v, tau, plant)``: the same q̈ from q alone, for the explicit scheme's
      stages (no M there), and ``<prefix>_nominal_ddq(q, trig, v, tau)``: the nominal model's q̈, for
      ``T_d = q̈_true − q̈_nominal`` (rad/s², docs/method.md §1): each by ABA or the tree solve, whichever
      has fewer instructions (as :func:`fdo_pin.model.dynamics.dynamics_functions` chooses);
    * ``<prefix>_factor(J)`` and ``<prefix>_apply(factor, b)``: ``x = J⁻¹ b`` for a symmetric positive
      definite J with M's sparsity (the friction solve's ``M + h diag(w)``, or M), by the same tree
      ``Lᵀ D L`` (:func:`fdo_pin.model.dynamics.tree_factor`, :func:`~fdo_pin.model.dynamics.tree_apply`)
      unrolled into straight-line code, only the ancestor pattern of J read, factor and solve apart so
      that the friction solve's last step reuses its previous factorization.
    """
    nominal = TreeModel.from_robot(robot)
    n = nominal.dof
    q, v, tau = (SX.sym(label, n) for label in ("q", "v", "tau"))
    plant = SX.sym("plant", 2 * n + 1)
    true = true_tree(nominal, plant)

    def fewest(name, tree, inputs, labels):
        candidates = [ca.Function(name, inputs, [ca.cse(method(tree, q, v, tau))], labels, ["ddq"])
                      for method in FORWARD_DYNAMICS_METHODS.values()]
        return min(candidates, key=lambda f: f.n_instructions())

    mass_matrix, rhs = SX.sym("M", n, n), SX.sym("b", n)
    mass = ca.Function(f"{prefix}_M", [q, plant], [ca.cse(ca.densify(crba(true, q)))], ["q", "plant"], ["M"])
    given_mass = tree_solve(true, mass_matrix, tau - rnea(true, q, v, SX.zeros(n, 1)))
    ddq = ca.Function(f"{prefix}_ddq", [q, v, tau, plant, mass_matrix], [ca.cse(given_mass)],
                      ["q", "v", "tau", "plant", "M"], ["ddq"])
    forward = fewest(f"{prefix}_forward", true, [q, v, tau, plant], ["q", "v", "tau", "plant"])
    nominal_ddq = fewest(f"{prefix}_nominal_ddq", nominal, [q, v, tau], ["q", "v", "tau"])
    pattern = factor_pattern(nominal)
    factors = tree_factor(nominal, mass_matrix)
    factor = ca.Function(f"{prefix}_factor", [mass_matrix], [ca.cse(ca.vertcat(*[factors[k, i] for k, i in pattern]))],
                         ["J"], ["factor"])
    packed, unpacked = SX.sym("factor", len(pattern)), SX(n, n)
    for index, (k, i) in enumerate(pattern):
        unpacked[k, i] = packed[index]
    apply = ca.Function(f"{prefix}_apply", [packed, rhs], [ca.cse(tree_apply(nominal, unpacked, rhs))],
                        ["factor", "b"], ["x"])
    return (*[with_trigonometry(f) for f in (mass, ddq, forward, nominal_ddq)], factor, apply)


class _Run(ctypes.Structure):
    """Mirror of ``fdo_run`` in native_loop.c (field order and types must match)."""

    _fields_ = [
        *[(name, ctypes.c_int) for name in ("steps", "substeps", "scheme", "has_friction", "edge_count")],
        *[(name, ctypes.c_double) for name in ("dt", "quantum", "smoothing")],
        *[(name, ctypes.c_void_p) for name in (
            "q_ref", "v_ref", "a_ref", "noise", "edge_times", "edge_torques", "viscous", "coulomb", "plant",
            "params", "q", "v", "state", "rec_q", "rec_v", "rec_tau", "rec_td", "rec_diagnostics")],
        *[(name, ctypes.c_int) for name in ("next", "fault", "fault_detail")],
        *[(name, ctypes.c_int) for name in (
            "drive_on", "feedback_every", "difference", "delay_samples", "ring_size", "flexible_on", "encoder_on_rotor")],
        *[(name, ctypes.c_double) for name in ("filter_gain", "delay_fraction", "lag_rate")],
        *[(name, ctypes.c_void_p) for name in (
            "drive_quantum", "torque_noise", "stiffness", "damping", "inverse_rotor", "rotor_mass", "rotor_viscous",
            "rotor_coulomb", "drive_state", "commands", "rotor")],
        ("reversal_on", ctypes.c_int),
        *[(name, ctypes.c_void_p) for name in ("reversal_viscous", "reversal_coulomb", "reversal_previous")],
    ]


def _glue_header(controller_symbol: str, plant_prefix: str, functions: list[ca.Function], dof: int,
                 state_size: int, diagnostics_size: int) -> str:
    """``native_glue.h``: the names and sizes native_loop.c is compiled against."""
    factor_size = next(f for f in functions if f.name() == f"{plant_prefix}_factor").nnz_out(0)
    sizes = {"ARG": max(f.sz_arg() for f in functions), "RES": max(f.sz_res() for f in functions),
             "IW": max(f.sz_iw() for f in functions), "W": max(f.sz_w() for f in functions)}
    return "\n".join([
        "/* generated by fdo_pin.sim.native: what native_loop.c is compiled against */",
        f'#include "{controller_symbol}_step.h"',
        f'#include "{plant_prefix}.h"',
        f"#define FDO_N {dof}",
        f"#define FDO_STATE_SIZE {state_size}",
        f"#define FDO_DIAGNOSTICS_SIZE {diagnostics_size}",
        f"#define FDO_STEP {controller_symbol}_step",
        f"#define FDO_WORKSPACE {controller_symbol}_workspace",
        f"#define FDO_PLANT_DDQ {plant_prefix}_ddq",
        f"#define FDO_PLANT_M {plant_prefix}_M",
        f"#define FDO_PLANT_FORWARD {plant_prefix}_forward",
        f"#define FDO_PLANT_NOMINAL_DDQ {plant_prefix}_nominal_ddq",
        f"#define FDO_PLANT_FACTOR {plant_prefix}_factor",
        f"#define FDO_PLANT_APPLY {plant_prefix}_apply",
        f"#define FDO_PLANT_FACTOR_SIZE {factor_size}",
        *[f"#define FDO_PLANT_SZ_{key} {max(1, value)}" for key, value in sizes.items()],
        *[f"#define {name} {value!r}" for name, value in SOLVER_CONSTANTS.items()],
        "",
    ])


@dataclass
class NativeLibrary:
    """A loaded native loop for one (robot, controller): :meth:`run` is ``fdo_native_run``."""

    path: Path
    dof: int
    parameter_count: int  # floats of the controller's params vector
    state_size: int  # floats of the controller's state
    diagnostics_size: int  # floats per sample of the controller's diagnostics block

    def __post_init__(self) -> None:
        self._run = ctypes.CDLL(str(self.path))["fdo_native_run"]
        self._run.argtypes = [ctypes.POINTER(_Run), ctypes.c_int]
        self._run.restype = ctypes.c_int

    def run(self, run: _Run, end: int) -> int:
        """Run samples ``run.next .. end − 1`` (``end`` is clamped to ``run.steps``); the fault code, 0 if none."""
        return self._run(ctypes.byref(run), end)


@functools.lru_cache(maxsize=None)
def _load(path: Path, dof: int, parameter_count: int, state_size: int, diagnostics_size: int) -> NativeLibrary:
    return NativeLibrary(path, dof, parameter_count, state_size, diagnostics_size)


_PLANTS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()  # robot -> its plant Functions
_LOADED: dict[int, NativeLibrary] = {}  # id(controller) -> its library, dropped with the controller


def native_library(robot: Robot, controller: Controller) -> NativeLibrary:
    """Generate, compile and load (or load from the cache, or from this process) the native loop.

    ``controller`` must have been built with ``function_name=controller_prefix(robot, name)``.
    The same (robot, controller) objects get the loaded library back at no cost (a sweep builds
    them once), a robot's plant Functions are built once, and a library file is loaded once per
    process; nothing is kept alive for the caller. Raises :class:`fdo_pin.deploy.compile.CompilerMissing`
    without a C compiler, :class:`fdo_pin.errors.FdoPinError` for a controller named otherwise.
    """
    key = id(controller)  # a controller belongs to one robot; identity, as a frozen dataclass compares by value
    if key not in _LOADED:
        _LOADED[key] = _build(robot, controller)
        weakref.finalize(controller, _LOADED.pop, key, None)
    return _LOADED[key]


def _build(robot: Robot, controller: Controller) -> NativeLibrary:
    symbol = controller_prefix(robot, controller.name)
    if controller.step.name() != symbol:
        raise FdoPinError("controller", f"the native plant needs it built with function_name={symbol!r}, "
                                        f"not {controller.step.name()!r}")
    compiler = find_compiler()
    plant_prefix = f"{c_identifier(robot.name)}_plant"
    if robot not in _PLANTS:
        _PLANTS[robot] = list(plant_functions(robot, plant_prefix))
    functions = _PLANTS[robot]
    generated = describe_generated(controller)
    glue = _glue_header(symbol, plant_prefix, functions, robot.dof, controller.state_size, generated.diagnostics_size)
    extra = [f.serialize().encode() for f in functions] + [LOOP_SOURCE.read_bytes(), glue.encode(),
                                                           Path(__file__).read_bytes()]
    key = cache_key(robot, controller, compiler, extra)

    def sources(scratch: Path) -> list[Path]:
        _, controller_paths = generate_controller(robot, controller, np.zeros(controller.layout.size), scratch)
        plant_paths = write_casadi(functions, plant_prefix, scratch)
        (scratch / "native_glue.h").write_text(glue)
        loop = scratch / LOOP_SOURCE.name
        loop.write_bytes(LOOP_SOURCE.read_bytes())
        return [p for p in controller_paths + plant_paths if p.suffix == ".c"] + [loop]

    path, _ = cached_library(compiler, key, f"lib{symbol}_native.so", sources)
    return _load(path, robot.dof, controller.layout.size, controller.state_size, generated.diagnostics_size)


class NativeRun:
    """One run through a :class:`NativeLibrary`: :meth:`advance` runs samples up to ``end``.

    Every array handed to C is checked against (or broadcast to) the size the C loop reads, copied
    contiguous and kept alive here; ``record`` is written in place. With a drive (``inputs.drive``),
    its state through the run lives in a :class:`fdo_pin.sim.drive.Drive`'s arrays, which the C loop
    updates in place (the ring of commands in flight included, so the stack stays fixed-size).
    """

    def __init__(self, library: NativeLibrary, params: np.ndarray, inputs: RunInputs, q0: np.ndarray,
                 v0: np.ndarray, state0: np.ndarray) -> None:
        steps, n = inputs.times.size, library.dof
        self.record = Trace(steps, n, library.diagnostics_size)
        friction, drive = inputs.friction, inputs.drive
        link, rotor = (friction, None) if drive is None else drive.split_friction(friction)
        edges = inputs.external.edges.size
        given = {  # name: (array, the shape C reads)
            "q_ref": (inputs.q_ref, (steps, n)), "v_ref": (inputs.v_ref, (steps, n)), "a_ref": (inputs.a_ref, (steps, n)),
            "noise": (inputs.noise, (steps, 2, n)), "edge_times": (inputs.external.edges, (edges,)),
            "edge_torques": (inputs.external.values, (edges, n)),
            "viscous": (link.viscous if link else 0.0, (n,)), "coulomb": (link.coulomb if link else 0.0, (n,)),
            "plant": (inputs.plant_parameters, (2 * n + 1,)), "params": (params, (library.parameter_count,)),
            "q": (q0, (n,)), "v": (v0, (n,)), "state": (state0 if state0.size else 0.0, (max(1, library.state_size),)),
        }
        scalars = {"drive_on": 0}
        self._drive = None
        if drive is not None:
            self._drive = Drive(drive, inputs.dt, np.asarray(q0, float), np.asarray(v0, float))
            given |= {
                "drive_quantum": (drive.quantum, (n,)), "torque_noise": (drive.torque_noise, (steps, n)),
                "stiffness": (drive.spring_stiffness, (n,)), "damping": (drive.damping, (n,)),
                "inverse_rotor": (drive.inverse_rotor_inertia, (n,)),
                "rotor_mass": (np.where(drive.flexible, drive.rotor_inertia, 1.0), (n,)),
                "rotor_viscous": (rotor.viscous if rotor else 0.0, (n,)),
                "rotor_coulomb": (rotor.coulomb if rotor else 0.0, (n,)),
            }
            scalars = {"drive_on": 1, "feedback_every": drive.feedback_every, "difference": int(drive.difference),
                       "delay_samples": drive.delay_samples, "ring_size": self._drive.commands.shape[0],
                       "flexible_on": int(self._drive.rotor is not None), "encoder_on_rotor": int(drive.encoder_on_rotor),
                       "filter_gain": drive.filter_gain, "delay_fraction": drive.delay_fraction,
                       "lag_rate": drive.lag_rate}
        reversal = inputs.reversal
        if reversal is not None:
            given |= {"reversal_viscous": (reversal.viscous, (n,)), "reversal_coulomb": (reversal.coulomb, (n,)),
                      "reversal_previous": (v0, (n,))}  # updated in place by the C loop
            scalars["reversal_on"] = 1
        self._arrays = {name: None if array is None else _c_array(name, array, shape)
                        for name, (array, shape) in given.items()}
        pointers = {k: (None if a is None else a.ctypes.data) for k, a in self._arrays.items()}
        if self._drive is not None:  # updated in place by the C loop
            pointers |= {"drive_state": self._drive.state.ctypes.data, "commands": self._drive.commands.ctypes.data,
                         "rotor": None if self._drive.rotor is None else self._drive.rotor.ctypes.data}
        record = self.record
        self._struct = _Run(
            steps=steps, substeps=inputs.substeps, scheme=FRICTION_SCHEMES.index(inputs.scheme),
            has_friction=int(friction is not None), edge_count=inputs.external.edges.size,
            dt=inputs.dt, quantum=inputs.quantum, smoothing=friction.smoothing_velocity if friction else 1.0,
            rec_q=record.q.ctypes.data, rec_v=record.v.ctypes.data, rec_tau=record.tau.ctypes.data,
            rec_td=record.td.ctypes.data, rec_diagnostics=record.diagnostics.ctypes.data, next=0, **scalars,
            **pointers,
        )
        self._library = library

    @property
    def done(self) -> int:
        """Samples completed."""
        return self._struct.next

    def advance(self, end: int) -> tuple[int, int]:
        """Run samples ``done .. end − 1``; ``(fault, detail)``, fault 0 if none (see native_loop.c)."""
        fault = self._library.run(self._struct, end)
        return fault, self._struct.fault_detail


def _c_array(name: str, array, shape: tuple[int, ...]) -> np.ndarray:
    """``array`` as a C-contiguous float64 copy of exactly ``shape`` (broadcast if it can be)."""
    try:
        return np.array(np.broadcast_to(np.asarray(array, dtype=float), shape), dtype=float, order="C")
    except ValueError:
        raise FdoPinError(name, f"the native loop reads shape {shape}, got {np.shape(array)}") from None
