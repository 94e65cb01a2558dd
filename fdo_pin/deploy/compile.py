"""Compile generated C into a cached shared library and call the controller step through ctypes.

The library for (URDF, sidecar, controller, rule base, fdo-pin and CasADi versions, compiler and
flags) lives under ``$XDG_CACHE_HOME/fdo-pin/compiled/<sha256>/`` (default ``~/.cache``), so a
second run loads it without generating or compiling anything. Without a C compiler,
:class:`CompilerMissing` says so in one line and callers fall back to the CasADi backend.
"""

from __future__ import annotations

import ctypes
import functools
import hashlib
import os
import shutil
import subprocess
import tempfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import numpy as np

from .. import __version__
from ..control.controllers import Controller, build_controller
from ..errors import FdoPinError
from ..model.robot import Robot
from . import codegen
from .codegen import (
    C_FLAGS,
    GeneratedController,
    controller_prefix,
    describe_generated,
    generate_controller,
    io_offsets,
)

SHARED_FLAGS = ("-fPIC", "-shared", "-fno-semantic-interposition")


class CompilerMissing(FdoPinError):
    """No C compiler on PATH (or $CC)."""


def find_compiler() -> str:
    """``$CC``, else the first of cc, gcc, clang on PATH."""
    candidates = [os.environ["CC"]] if os.environ.get("CC") else ["cc", "gcc", "clang"]
    for candidate in candidates:
        found = shutil.which(candidate)
        if found:
            return found
    raise CompilerMissing(candidates[0], "no C compiler found; using the CasADi backend instead")


def cache_root() -> Path:
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "fdo-pin" / "compiled"


def _file_bytes(path: Path | None) -> bytes:
    return path.read_bytes() if path is not None and path.is_file() else b""


def cache_key(robot: Robot, controller: Controller, compiler: str, extra: Sequence[bytes] = ()) -> str:
    """sha256 over everything the library depends on (gains are inputs, so not them).

    Besides the URDF, sidecar, locks, controller, versions, compiler and flags, the key covers
    the serialized CasADi expression graph (so the observer's structure, e.g. its rule base) and
    the code generator's own source, so a change in fdo-pin's code that changes the generated C
    never loads a stale library. ``extra``: whatever else a library is built from (the native
    loop adds its plant Functions and C source).
    """
    version = _compiler_version(compiler)
    parts = [
        _file_bytes(robot.urdf_path), _file_bytes(robot.sidecar_path), repr(sorted(robot.locked.items())).encode(),
        controller.name.encode(), __version__.encode(), ca.__version__.encode(),
        compiler.encode(), version.encode(), " ".join(C_FLAGS + SHARED_FLAGS).encode(),
        controller.step.serialize().encode(), controller.initial.serialize().encode(),
        Path(codegen.__file__).read_bytes(), *extra,
    ]
    return hashlib.sha256(b"\0".join(parts)).hexdigest()[:24]


@functools.lru_cache(maxsize=None)
def _compiler_version(compiler: str) -> str:
    return subprocess.run([compiler, "--version"], capture_output=True, text=True, check=False).stdout


def compile_sources(compiler: str, sources: list[Path], output: Path, shared: bool) -> None:
    """``cc -std=c99 -O2 -Wall -Wextra -Werror [-fPIC -shared] sources -o output -lm``."""
    command = [compiler, *C_FLAGS, *(SHARED_FLAGS if shared else ()), *map(str, sources), "-o", str(output), "-lm"]
    result = subprocess.run(command, capture_output=True, text=True, check=False)
    if result.returncode != 0:
        first = next((line for line in result.stderr.splitlines() if "error" in line), result.stderr.strip())
        raise FdoPinError(output, f"C compilation failed: {first}")


class LibraryFunction:
    """Call a CasADi-generated C function ``name(arg, res, iw, w, mem)`` from Python (dense I/O).

    The shapes and work sizes come from the matching ``casadi.Function``; used to check the
    generated code against the Python Function and Pinocchio.
    """

    def __init__(self, library: ctypes.CDLL, function: ca.Function) -> None:
        self._call = library[function.name()]
        self._call.argtypes = [ctypes.c_void_p] * 4 + [ctypes.c_int]
        self._call.restype = ctypes.c_int
        self._function = function
        self._outputs = [np.zeros(function.size_out(i), order="F") for i in range(function.n_out())]
        self._iw = np.zeros(max(1, function.sz_iw()), dtype=np.int64)
        self._w = np.zeros(max(1, function.sz_w()))
        self._arg = (ctypes.c_void_p * max(1, function.sz_arg()))()
        self._res = (ctypes.c_void_p * max(1, function.sz_res()))()

    def __call__(self, *inputs: np.ndarray) -> list[np.ndarray]:
        buffers = [np.asfortranarray(np.asarray(x, dtype=float).reshape(self._function.size_in(i), order="F"))
                   for i, x in enumerate(inputs)]
        for i, buffer in enumerate(buffers):
            self._arg[i] = buffer.ctypes.data
        for i, output in enumerate(self._outputs):
            self._res[i] = output.ctypes.data
        status = self._call(self._arg, self._res, self._iw.ctypes.data, self._w.ctypes.data, 0)
        if status != 0:
            raise RuntimeError(f"{self._function.name()} returned {status}")
        return [output.copy() for output in self._outputs]


@dataclass
class CompiledController:
    """A loaded library: :meth:`step` has the simulator's StepFunction signature.

    It calls ``<prefix>_step_io`` on one buffer (two ctypes arguments): inputs are written into
    it with one ``np.concatenate``, the C side advances the state in place, and the state block
    returned is the one passed back next period, so it is never copied. That returned state is a
    view the next call overwrites: copy it to keep it (the simulator does not keep it).
    """

    library_path: Path
    generated: GeneratedController
    from_cache: bool

    def __post_init__(self) -> None:
        library = ctypes.CDLL(str(self.library_path))
        g = self.generated
        self._call = library[f"{g.prefix}_step_io"]
        self._call.argtypes = [ctypes.c_void_p, ctypes.c_void_p]
        self._call.restype = ctypes.c_int
        offsets = io_offsets(g)
        self._io = np.zeros(offsets["size"])
        self._work = np.zeros(sum(max(1, g.work_sizes[k]) for k in ("arg", "res", "iw", "w")))  # 8-byte slots
        n = g.dof
        self._inputs = self._io[: 5 * n]
        self._state = self._io[offsets["state"] : offsets["state"] + g.state_size]
        self._params = self._io[offsets["params"] : offsets["params"] + g.param_size]
        self._tau = self._io[offsets["tau"] : offsets["tau"] + n]
        self._diagnostics = self._io[offsets["diagnostics"] : offsets["diagnostics"] + g.diagnostics_size]
        self._pointers = (self._io.ctypes.data, self._work.ctypes.data)

    def step(self, q, v, q_ref, v_ref, a_ref, state, params):
        """One control period through the compiled C: ``(τ, state, diagnostics, status)`` as the
        CasADi Function gives them."""
        np.concatenate((q, v, q_ref, v_ref, a_ref), out=self._inputs)
        if state is not self._state:
            self._state[:] = state
        self._params[:] = params  # always: a caller may change its gains in place
        status = self._call(*self._pointers)
        if status < 0:
            raise RuntimeError(f"{self.generated.prefix}_step_io returned {status}")
        return self._tau.copy(), self._state, self._diagnostics.copy(), status


BACKENDS = ("auto", "compiled", "casadi")


def check_backend(backend: object) -> str:
    """``backend`` if it is one of :data:`BACKENDS`, else refused naming it."""
    if backend not in BACKENDS:
        raise FdoPinError(backend, f"unknown backend; choose from {', '.join(BACKENDS)}")
    return backend


def step_for_backend(robot: Robot, controller: Controller, backend: str):
    """``(step function or None for the CasADi VM, backend used, note)`` for ``backend``.

    ``auto`` and ``compiled`` compile (or load from the cache); without a C compiler both fall
    back to the CasADi backend with a one-line ``note`` for the user.
    """
    if check_backend(backend) == "casadi":
        return None, "casadi", None
    try:
        return compiled_controller(robot, controller.name, controller=controller).step, "compiled", None
    except CompilerMissing as missing:
        return None, "casadi", str(missing)


def compiled_controller(
    robot: Robot, controller_name: str, rule_base: str | None = None, controller: Controller | None = None
) -> CompiledController:
    """Generate, compile and load (or load from the cache) the step of ``controller_name``.

    ``controller``, if given, must have been built with ``function_name=controller_prefix(...)``.
    """
    compiler = find_compiler()
    prefix = controller_prefix(robot, controller_name)
    controller = controller or build_controller(robot, controller_name, rule_base, function_name=prefix)

    def sources(scratch: Path) -> list[Path]:
        _, paths = generate_controller(robot, controller, np.zeros(controller.layout.size), scratch)
        return [p for p in paths if p.suffix == ".c"]

    library, from_cache = cached_library(compiler, cache_key(robot, controller, compiler), f"lib{prefix}.so", sources)
    return CompiledController(library, describe_generated(controller), from_cache)


def cached_library(compiler: str, key: str, name: str, sources: Callable[[Path], list[Path]]) -> tuple[Path, bool]:
    """``(path, from_cache)`` of the shared library ``name`` under ``cache_root()/key``; if absent,
    ``sources(scratch)`` writes the C files into a scratch folder and they are compiled there, then
    moved in atomically (a concurrent run sees all or nothing)."""
    folder = cache_root() / key
    library = folder / name
    if library.is_file():
        return library, True
    folder.mkdir(parents=True, exist_ok=True)
    scratch = Path(tempfile.mkdtemp(dir=folder))
    try:
        compile_sources(compiler, sources(scratch), scratch / name, shared=True)
        os.replace(scratch / name, library)
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    return library, False
