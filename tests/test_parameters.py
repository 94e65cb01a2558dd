"""Parameters as named slices of one flat vector: sizes, offsets, ranges and refusals, worked out by hand."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from fdo_pin.control.parameters import Parameter, ParameterLayout, listed, parameter_numbers
from fdo_pin.errors import FdoPinError

LAYOUT = ParameterLayout((
    Parameter("kp", "N·m/rad", "proportional gain", per_joint=True, bounds=(0.0, 1e6)),
    Parameter("exp", "-", "odd exponent", constraint="odd", bounds=(1.0, 99.0)),
    Parameter("limit", "N·m", "effort limit", per_joint=True, constraint="limit", bounds=(0.0, 1e6)),
    Parameter("on", "-", "a switch", constraint="flag"),
    Parameter("offset", "rad", "an offset", size=2, constraint="any", bounds=(-1.0, 1.0)),
), dof=3)
GOOD = {"kp": [1.0, 2.0, 3.0], "exp": 5, "limit": [10.0, np.inf, 1e6], "on": 1, "offset": [-1.0, 1.0]}


def test_sizes_and_offsets_follow_the_declaration_order():
    assert LAYOUT.size == 3 + 1 + 3 + 1 + 2
    assert LAYOUT.offsets() == {"kp": slice(0, 3), "exp": slice(3, 4), "limit": slice(4, 7), "on": slice(7, 8),
                                "offset": slice(8, 10)}
    checked = LAYOUT.check({**GOOD, "kp": 7}, "cfg")  # a scalar broadcast to every joint
    vector = LAYOUT.pack(checked)
    assert vector.tolist() == [7.0, 7.0, 7.0, 5.0, 10.0, np.inf, 1e6, 1.0, -1.0, 1.0]
    assert LAYOUT.unpack(vector) == {"kp": [7.0] * 3, "exp": [5.0], "limit": [10.0, np.inf, 1e6], "on": [1.0],
                                     "offset": [-1.0, 1.0]}


def test_the_range_text_says_each_constraint():
    texts = [p.range_text() for p in LAYOUT.parameters]
    assert texts == ["0 < kp ≤ 1e+06 N·m/rad", "1 ≤ exp ≤ 99, odd", "0 < limit ≤ 1e+06 N·m or inf (none)", "on = 0 or 1",
                     "-1 ≤ offset ≤ 1 rad"]


@pytest.mark.parametrize("name, value, message", [
    ("kp", [1.0, 0.0, 3.0], "parameter 'kp' is outside its range 0 < kp ≤ 1e+06 N·m/rad: got [1, 0, 3]"),
    ("kp", [1.0, np.inf, 3.0], "parameter 'kp' is outside its range 0 < kp ≤ 1e+06 N·m/rad: got [1, inf, 3]"),
    ("kp", [1.0, np.nan, 3.0], "parameter 'kp' is NaN"),
    ("exp", 4, "parameter 'exp' must be a positive odd integer, got 4"),
    ("exp", 5.5, "parameter 'exp' must be a positive odd integer, got 5.5"),
    ("limit", [1e6 * (1 + 1e-15), 1.0, 1.0], "parameter 'limit' is outside its range 0 < limit ≤ 1e+06 N·m or inf "
                                              "(none): got [1e+06, 1, 1]"),
    ("limit", [-np.inf, 1.0, 1.0], "parameter 'limit' is outside its range 0 < limit ≤ 1e+06 N·m or inf (none): "
                                   "got [-inf, 1, 1]"),
    ("on", 0.5, "parameter 'on' must be 0 or 1, got 0.5"),
    ("offset", [-1.0 - 1e-15, 0.0], "parameter 'offset' is outside its range -1 ≤ offset ≤ 1 rad: got [-1, 0]"),
    ("offset", [0.0, 0.0, 0.0], "parameter 'offset' needs 2 value(s), got 3"),
    ("kp", "1.0", "parameter 'kp' must be a number or a flat list of numbers, got '1.0'"),
    ("kp", [True, 1.0, 1.0], "parameter 'kp' must be a number or a flat list of numbers, got [True, 1.0, 1.0]"),
    ("kp", [[1.0], [2.0], [3.0]], "parameter 'kp' must be a number or a flat list of numbers, got [[1.0], [2.0], [3.0]]"),
    ("kp", [], "parameter 'kp' must be a number or a flat list of numbers, got []"),
    ("kp", 10**400, f"parameter 'kp' is too large for a float, got {10**400!r:.80}"),
])
def test_a_bad_value_is_one_line_naming_the_source_and_the_parameter(name, value, message):
    with pytest.raises(FdoPinError) as error:
        LAYOUT.check({**GOOD, name: value}, "gains.toml")
    assert error.value.source == "gains.toml" and error.value.problem == message


def test_missing_and_unknown_names_are_refused():
    with pytest.raises(FdoPinError, match=r"^cfg: unknown parameter\(s\) \['kd'\]; known: \['exp', 'kp', 'limit', "
                                          r"'offset', 'on'\]$"):
        LAYOUT.check({**GOOD, "kd": 1.0}, "cfg")
    without = {k: v for k, v in GOOD.items() if k != "on"}
    with pytest.raises(FdoPinError, match=r"^cfg: parameter 'on' has no value$"):
        LAYOUT.check(without, "cfg")
    with pytest.raises(FdoPinError, match=r"^values: parameter 'on' has no value$"):
        LAYOUT.pack(without)
    with pytest.raises(FdoPinError, match=r"^values: parameter 'kp' needs 3 number\(s\), got \[1.0, 2.0\]$"):
        LAYOUT.pack({**GOOD, "kp": [1.0, 2.0]})
    for refuse in (LAYOUT.check, lambda v, *_: LAYOUT.pack(v)):
        with pytest.raises(FdoPinError, match=r"^values: must be a mapping of parameter name to numbers, got list$"):
            refuse([1.0], "cfg")


def test_the_symbolic_range_test_agrees_with_the_check_on_the_boundaries():
    """The step's own test of its params (``within_ranges``) against :meth:`check`: the same answer at each bound,
    an ulp past it, at +inf and at NaN (oddness and flags are left to the check)."""
    vector = ca.SX.sym("p", LAYOUT.size)
    inside = ca.Function("inside", [vector], [LAYOUT.within_ranges(vector)])
    cases = [({}, True), ({"kp": [1e6, 1e6, 1e6]}, True), ({"kp": [np.nextafter(1e6, 2e6), 1.0, 1.0]}, False),
             ({"kp": [0.0, 1.0, 1.0]}, False), ({"kp": [5e-324, 1.0, 1.0]}, True), ({"limit": [np.inf] * 3}, True),
             ({"limit": [-np.inf, 1.0, 1.0]}, False), ({"offset": [-1.0, 1.0]}, True),
             ({"offset": [np.nextafter(-1.0, -2.0), 0.0]}, False), ({"on": np.nan}, False), ({"exp": np.inf}, False),
             ({"exp": 99.0}, True), ({"exp": 101.0}, False)]
    for change, expected in cases:
        values = {**GOOD, **change}
        vector_values = np.concatenate([np.broadcast_to(np.asarray(values[p.name], dtype=float), (p.length(3),))
                                        for p in LAYOUT.parameters])
        assert bool(inside(vector_values)) is expected, change
        try:
            LAYOUT.check(values, "cfg")
            checked = True
        except FdoPinError:
            checked = False
        assert checked is expected, change


def test_listed_cuts_a_long_list_after_eight():
    assert listed(np.array([2.5])) == "2.5"
    assert listed(np.arange(8.0)) == "[0, 1, 2, 3, 4, 5, 6, 7]"
    assert listed(np.arange(9.0)) == "[0, 1, 2, 3, 4, 5, 6, 7, ...]"
    assert parameter_numbers(np.array([[1, 2]])[0], "cfg", "kp").tolist() == [1.0, 2.0]
    with pytest.raises(FdoPinError, match="must be a number or a flat list"):
        parameter_numbers(np.array([[1.0, 2.0]]), "cfg", "kp")


@pytest.mark.parametrize("kwargs, message", [
    ({"constraint": "even", "bounds": (0.0, 1.0)}, "unknown constraint 'even'"),
    ({"bounds": None}, "needs finite bounds (low, high), got None"),
    ({"bounds": (0.0, np.inf)}, "needs finite bounds (low, high), got (0.0, inf)"),
    ({"bounds": (2.0, 1.0)}, "needs finite bounds (low, high), got (2.0, 1.0)"),
    ({"constraint": "odd", "bounds": (-1.0, 1.0)}, "a odd parameter cannot have low < 0"),
])
def test_a_declaration_that_cannot_be_checked_is_a_programming_error(kwargs, message):
    with pytest.raises(ValueError) as error:
        Parameter("x", "-", "doc", **kwargs)
    assert str(error.value) == f"parameter 'x': {message}"
