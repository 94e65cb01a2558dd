"""Controller parameters: named slices of one flat vector, validated once at the edge.

A controller's gains are inputs of its CasADi Function (``params``), not constants baked into
the expression, so a gain change needs no new C code. Each :class:`Parameter` declares its
size (1 or one per joint), unit and constraint; a :class:`ParameterLayout` packs a dict of values
into the vector, checks them, and hands out symbolic slices while the Function is built.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Mapping
from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..errors import FdoPinError

CONSTRAINTS = ("any", "positive", "nonnegative", "odd", "flag", "limit")


@dataclass(frozen=True)
class Parameter:
    """One named parameter. ``per_joint`` parameters have ``dof`` entries, others ``size``.

    ``bounds = (low, high)`` is its documented range in ``unit``, finite, checked on every value: a
    value outside it is refused, saying the range (:meth:`range_text`, which the generated C header
    also prints beside the parameter). ``constraint`` adds what a range cannot say: "positive"
    excludes ``low = 0`` itself, "odd" asks for an odd integer, "flag" for 0 or 1, and "limit" (an
    effort limit) allows ``+inf`` (no limit) beyond ``high``.
    """

    name: str
    unit: str
    doc: str
    per_joint: bool = False
    size: int = 1
    # one of CONSTRAINTS: "odd" = positive odd integer, "flag" = 0 or 1, "limit" = positive or +inf
    constraint: str = "positive"
    bounds: tuple[float, float] | None = None

    def __post_init__(self) -> None:  # a programming error, not user input
        if self.constraint not in CONSTRAINTS:
            raise ValueError(f"parameter {self.name!r}: unknown constraint {self.constraint!r}")
        if self.constraint == "flag" and self.bounds is None:
            object.__setattr__(self, "bounds", (0.0, 1.0))
        if (self.bounds is None or len(self.bounds) != 2 or not all(math.isfinite(b) for b in self.bounds)
                or not self.bounds[0] <= self.bounds[1]):
            raise ValueError(f"parameter {self.name!r}: needs finite bounds (low, high), got {self.bounds!r}")
        if self.constraint in ("positive", "odd", "limit") and self.bounds[0] < 0:
            raise ValueError(f"parameter {self.name!r}: a {self.constraint} parameter cannot have low < 0")

    def length(self, dof: int) -> int:
        """Floats this parameter takes in the params vector: ``dof`` if per joint, else its size."""
        return dof if self.per_joint else self.size

    def range_text(self) -> str:
        """The documented range, e.g. ``0 ≤ k ≤ 4e+12 1/s²`` or ``0 < sigma ≤ 2e+06 1/s``."""
        low, high = self.bounds
        if self.constraint == "flag":
            return f"{self.name} = 0 or 1"
        unit = "" if self.unit == "-" else f" {self.unit}"
        kind = ", odd" if self.constraint == "odd" else ""
        extra = " or inf (none)" if self.constraint == "limit" else ""
        return f"{low:g} {'<' if self._excludes_low() else '≤'} {self.name} ≤ {high:g}{unit}{extra}{kind}"

    def within_range(self, values: ca.SX) -> ca.SX:
        """1 for each entry of ``values`` (symbolic, this parameter's slice) that lies in the documented
        range, as :meth:`check_values` tests it (``+inf`` allowed for a "limit"; a NaN fails), else 0.
        The step's own test (:func:`fdo_pin.control.controllers.base.build_step`): values that did
        not pass :meth:`check_values` reach generated C too. Oddness and flags are not tested: any
        value in the range gives a finite torque. A range symmetric about 0 is one test, ``|x| ≤ high``."""
        low, high = self.bounds
        if low == -high and not self._excludes_low():
            return ca.fabs(values) <= high
        above = values > low if self._excludes_low() else values >= low
        below = ca.logic_or(values <= high, values == np.inf) if self.constraint == "limit" else values <= high
        return ca.logic_and(above, below)

    def _excludes_low(self) -> bool:
        return self.constraint in ("positive", "limit") and self.bounds[0] == 0

    def check_values(self, values: np.ndarray, source: object) -> None:
        """Refuse, naming ``source``, any of ``values`` (floats) outside this parameter's declaration."""
        low, high = self.bounds
        name, constraint = self.name, self.constraint
        if np.any(np.isnan(values)):
            raise FdoPinError(source, f"parameter {name!r} is NaN")
        bounded = values[values != np.inf] if constraint == "limit" else values  # +inf: no limit
        above_low = bounded > low if self._excludes_low() else bounded >= low
        if not np.all(above_low & (bounded <= high)):
            raise FdoPinError(source, f"parameter {name!r} is outside its range {self.range_text()}: got {listed(values)}")
        if constraint == "odd" and np.any((values != np.round(values)) | (np.round(values) % 2 != 1)):
            raise FdoPinError(source, f"parameter {name!r} must be a positive odd integer, got {listed(values)}")
        if constraint == "flag" and np.any((values != 0) & (values != 1)):
            raise FdoPinError(source, f"parameter {name!r} must be 0 or 1, got {listed(values)}")


def listed(values: np.ndarray) -> str:
    """``values`` for a message: a number, or a list (a long one cut after 8)."""
    shown = [float(v) for v in values[:8]]
    text = f"{shown[0]:g}" if values.size == 1 else "[" + ", ".join(f"{v:g}" for v in shown)
    return text if values.size == 1 else text + (", ...]" if values.size > 8 else "]")


def parameter_numbers(raw: object, source: object, name: str) -> np.ndarray:
    """``raw`` (a number, a flat list of numbers or a 1-D numeric array) as a flat float array;
    anything else (a string, a bool, a nested list, an integer too large for a float) is refused
    naming ``source`` and the parameter."""
    def refuse() -> FdoPinError:
        return FdoPinError(source, f"parameter {name!r} must be a number or a flat list of numbers, got {raw!r:.80}")

    if isinstance(raw, np.ndarray):
        if raw.dtype.kind not in "iuf" or raw.ndim > 1:
            raise refuse()
        return raw.astype(float).reshape(-1)
    items = list(raw) if isinstance(raw, (list, tuple)) else [raw]
    if not items or any(isinstance(v, (bool, np.bool_)) or not isinstance(v, numbers.Real) for v in items):
        raise refuse()
    try:
        return np.array([float(v) for v in items], dtype=float)
    except OverflowError:
        raise FdoPinError(source, f"parameter {name!r} is too large for a float, got {raw!r:.80}") from None


@dataclass(frozen=True)
class ParameterLayout:
    """The ordered parameters of one controller for a ``dof``-joint robot."""

    parameters: tuple[Parameter, ...]
    dof: int

    @property
    def size(self) -> int:
        """Floats of the whole params vector."""
        return sum(p.length(self.dof) for p in self.parameters)

    def offsets(self) -> dict[str, slice]:
        """``name -> slice`` into the flat vector."""
        out, start = {}, 0
        for parameter in self.parameters:
            out[parameter.name] = slice(start, start + parameter.length(self.dof))
            start += parameter.length(self.dof)
        return out

    def symbols(self, vector: ca.SX) -> dict[str, ca.SX]:
        """Symbolic slices of the Function's ``params`` input, by name."""
        return {name: vector[part] for name, part in self.offsets().items()}

    def within_ranges(self, vector: ca.SX) -> ca.SX:
        """1 if every parameter of the ``params`` vector lies in its documented range
        (:meth:`Parameter.within_range`, entry by entry), else 0."""
        parts = self.symbols(vector)
        inside = ca.vertcat(*[parameter.within_range(parts[parameter.name]) for parameter in self.parameters])
        return ca.sum1(inside) == inside.numel()

    def check(self, values: Mapping[str, object], source: object) -> dict[str, np.ndarray]:
        """Validate ``values`` (all parameters, scalars broadcast per joint) into arrays."""
        if not isinstance(values, Mapping):
            raise FdoPinError("values", f"must be a mapping of parameter name to numbers, got {type(values).__name__}")
        known = {p.name for p in self.parameters}
        unknown = sorted(set(values) - known, key=str)
        if unknown:
            raise FdoPinError(source, f"unknown parameter(s) {unknown}; known: {sorted(known)}")
        out = {}
        for parameter in self.parameters:
            if parameter.name not in values:
                raise FdoPinError(source, f"parameter {parameter.name!r} has no value")
            array = parameter_numbers(values[parameter.name], source, parameter.name)
            length = parameter.length(self.dof)
            if array.size == 1 and length > 1:
                array = np.full(length, array[0])
            if array.size != length:
                raise FdoPinError(
                    source, f"parameter {parameter.name!r} needs {length} value(s), got {array.size}"
                )
            parameter.check_values(array, source)
            out[parameter.name] = array
        return out

    def pack(self, values: Mapping[str, np.ndarray]) -> np.ndarray:
        """Flat vector from checked values (see :meth:`check`); refused, naming ``values``, unless
        they are a mapping with every parameter at its size."""
        if not isinstance(values, Mapping):
            raise FdoPinError("values", f"must be a mapping of parameter name to numbers, got {type(values).__name__}")
        parts = []
        for parameter in self.parameters:
            if parameter.name not in values:
                raise FdoPinError("values", f"parameter {parameter.name!r} has no value")
            try:
                part = np.asarray(values[parameter.name], dtype=float).reshape(-1)
            except (TypeError, ValueError):
                part = None
            if part is None or part.size != parameter.length(self.dof):
                raise FdoPinError("values", f"parameter {parameter.name!r} needs {parameter.length(self.dof)} "
                                            f"number(s), got {values[parameter.name]!r:.80}")
            parts.append(part)
        return np.concatenate(parts)

    def unpack(self, vector: np.ndarray) -> dict[str, list[float]]:
        """``name -> list`` from a flat vector (for logs and reports)."""
        return {name: np.asarray(vector[part]).tolist() for name, part in self.offsets().items()}

