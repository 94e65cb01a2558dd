"""The one rule for what commands print: strict JSON (non-finite -> null), exit statuses."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from fdo_pin.output import emit, plain, to_json


def strict_loads(text: str):
    """json.loads that refuses the NaN / Infinity tokens Python's own json accepts."""
    def refuse(token):
        raise ValueError(f"non-standard JSON token {token}")
    return json.loads(text, parse_constant=refuse)


def test_non_finite_numbers_become_null_and_numpy_becomes_plain():
    document = {"a": np.array([1.0, np.nan, np.inf]), "b": (np.float64(-np.inf), np.int64(3)), "c": Path("/x"),
                "d": [{"e": float("nan")}], 4: True}
    assert plain(document) == {"a": [1.0, None, None], "b": [None, 3], "c": "/x", "d": [{"e": None}], "4": True}
    assert strict_loads(to_json(document)) == plain(document)


def test_a_value_json_cannot_hold_is_an_error_not_a_bad_document():
    with pytest.raises(TypeError):
        to_json({"x": object()})


def test_emit_prints_json_or_text(capsys):
    emit(True, {"x": np.nan}, "unused")
    emit(False, {"x": 1}, lambda: "readable")
    assert capsys.readouterr().out == '{\n  "x": null\n}\nreadable\n'
