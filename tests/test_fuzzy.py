"""The fuzzy basis of eq. 6: normalization, rule counts, a hand-computed value, D12 defaults."""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fdo_pin.control.fuzzy import RuleBase, default_rule_base, default_sets
from fdo_pin.errors import FdoPinError


def _basis(rule_base: RuleBase, q, v, centres, widths) -> np.ndarray:
    n = rule_base.dof
    qs, vs = ca.SX.sym("q", n), ca.SX.sym("v", n)
    cs, ws = ca.SX.sym("c", centres.size), ca.SX.sym("w", widths.size)
    function = ca.Function("xi", [qs, vs, cs, ws], [rule_base.basis(qs, vs, cs, ws)])
    return np.array(function(q, v, centres, widths))


def d12():
    """The sets for the paper's sin(0.2πt) on both joints (called in each test, so that mutmut sees who uses them)."""
    return default_sets(np.array([-1.0, -1.0]), np.array([1.0, 1.0]), np.array([0.2 * math.pi] * 2))


def test_default_sets_reproduce_d12_for_the_paper_sine():
    D12 = d12()
    centres = D12["fuzzy_centres"].reshape(4, 3)
    assert np.allclose(centres[:2], [[-1, 0, 1]] * 2)
    assert np.allclose(centres[2:], [[-0.2 * math.pi, 0, 0.2 * math.pi]] * 2)
    assert np.allclose(D12["fuzzy_widths"], [0.8, 0.8, 0.8 * 0.2 * math.pi, 0.8 * 0.2 * math.pi])


def test_full_state_basis_has_81_rules_each_column_normalized_and_equal():
    D12 = d12()
    rule_base = RuleBase("full-state", 2)
    xi = _basis(rule_base, [0.3, -0.2], [0.1, 0.4], D12["fuzzy_centres"], D12["fuzzy_widths"])
    assert xi.shape == (81, 2)
    assert np.allclose(xi.sum(axis=0), 1.0)
    assert np.allclose(xi[:, 0], xi[:, 1], rtol=1e-14, atol=0)  # ξ down to 4e-6
    assert np.all(xi > 0)


def test_full_state_basis_equals_hand_computed_product_inference():
    D12 = d12()
    rule_base = RuleBase("full-state", 2)
    x = np.array([0.3, -0.2, 0.1, 0.4])
    centres, widths = D12["fuzzy_centres"].reshape(4, 3), D12["fuzzy_widths"]
    memberships = np.exp(-(((x[:, None] - centres) / widths[:, None]) ** 2))
    firing = np.einsum("a,b,c,d->abcd", *memberships).reshape(-1)  # first input slowest
    expected = np.sort(firing / firing.sum())
    xi = _basis(rule_base, x[:2], x[2:], D12["fuzzy_centres"], D12["fuzzy_widths"])
    assert np.allclose(np.sort(xi[:, 0]), expected, rtol=1e-12, atol=0)


def test_per_joint_basis_uses_each_joints_own_state():
    rule_base = RuleBase("per-joint", 3)
    sets = default_sets(np.full(3, -1.0), np.full(3, 1.0), np.full(3, 1.0))
    xi = _basis(rule_base, [0.5, 0.5, -0.7], [0.1, 0.1, 0.9], sets["fuzzy_centres"], sets["fuzzy_widths"])
    assert xi.shape == (9, 3)
    assert np.allclose(xi.sum(axis=0), 1.0)
    assert np.allclose(xi[:, 0], xi[:, 1], rtol=1e-14, atol=0)  # same (q_i, q̇_i)
    assert not np.allclose(xi[:, 0], xi[:, 2])


@pytest.mark.parametrize("kind", ["full-state", "per-joint"])
def test_the_squared_norms_are_those_of_the_basis_columns(kind):
    """``basis_and_squared_norms`` gives the basis and, as a product over the inputs, ``Σ_r ξ_ri²`` of each
    column summed by numpy, near the sets and far outside them (where ξ concentrates on one rule: ‖ξ‖² → 1)."""
    rule_base = RuleBase(kind, 2)
    sets = default_sets(np.full(2, -1.0), np.full(2, 1.0), np.full(2, 1.0))
    qs, vs, cs, ws = ca.SX.sym("q", 2), ca.SX.sym("v", 2), ca.SX.sym("c", 12), ca.SX.sym("w", 4)
    function = ca.Function("xi", [qs, vs, cs, ws], list(rule_base.basis_and_squared_norms(qs, vs, cs, ws)))
    for q, v in (([0.3, -0.2], [0.1, 0.4]), ([0.9, 0.0], [-0.6, 0.2]), ([50.0, -30.0], [-40.0, 30.0])):
        xi, squared = (np.array(x) for x in function(q, v, sets["fuzzy_centres"], sets["fuzzy_widths"]))
        assert np.allclose(xi, _basis(rule_base, q, v, sets["fuzzy_centres"], sets["fuzzy_widths"]), rtol=0, atol=0)
        assert squared.shape == (1, 2)
        assert np.allclose(squared.ravel(), (xi**2).sum(axis=0), rtol=1e-14, atol=0)
    assert np.allclose(squared, 1.0)  # the last state is far outside every set


def test_full_state_rule_base_is_refused_when_it_explodes():
    with pytest.raises(FdoPinError) as refused:
        RuleBase("full-state", 7)
    assert str(refused.value) == "full-state: 3^14 = 4782969 rules for 7 joints; use the per-joint rule base"
    assert RuleBase("full-state", 2, sets=10).rules == 10_000  # at the limit: accepted
    with pytest.raises(FdoPinError, match="^full-state: 11\\^4 = 14641 rules for 2 joints"):
        RuleBase("full-state", 2, sets=11)
    with pytest.raises(FdoPinError) as refused:
        RuleBase("fancy", 2)
    assert str(refused.value) == "fancy: unknown rule base; choose from full-state, per-joint"


def test_the_default_rule_base_is_the_papers_up_to_two_joints():
    assert [default_rule_base(dof) for dof in (1, 2, 3, 7)] == ["full-state", "full-state", "per-joint", "per-joint"]
    assert [RuleBase(default_rule_base(dof), dof).rules for dof in (1, 2, 3)] == [9, 81, 9]


def test_default_sets_follow_an_asymmetric_range_and_keep_a_minimum_span():
    """Five sets: joint 1 visits [0.2, 1.4] rad at up to 0.5 rad/s; joint 2 sits still at 0.5 rad, so its sets get the
    minimum half-span 0.1 rad and speed 0.1 rad/s. Centres spaced evenly, widths 0.8 × the spacing."""
    sets = default_sets(np.array([0.2, 0.5]), np.array([1.4, 0.5]), np.array([0.5, 0.02]), sets=5)
    assert sorted(sets) == ["fuzzy_centres", "fuzzy_widths"]
    assert np.allclose(sets["fuzzy_centres"], [0.2, 0.5, 0.8, 1.1, 1.4, 0.4, 0.45, 0.5, 0.55, 0.6,  # q_1, q_2
                                               -0.5, -0.25, 0.0, 0.25, 0.5, -0.1, -0.05, 0.0, 0.05, 0.1],  # q̇_1, q̇_2
                       rtol=0, atol=1e-15)
    assert np.allclose(sets["fuzzy_widths"], [0.24, 0.04, 0.2, 0.04], rtol=0, atol=1e-15)


def test_a_state_far_outside_every_set_gives_the_edge_rule_not_nan():
    # the plain Π μ / Σ Π μ underflows to 0/0 here: q is 60 widths beyond the last set
    rule_base = RuleBase("per-joint", 2)
    sets = default_sets(np.full(2, -1.0), np.full(2, 1.0), np.full(2, 0.1))
    xi = _basis(rule_base, [50.0, -3.0], [-40.0, 0.0], sets["fuzzy_centres"], sets["fuzzy_widths"])
    assert np.all(np.isfinite(xi)) and np.allclose(xi.sum(axis=0), 1.0)
    # joint 1: q beyond the high set, q̇ beyond the low set -> rule (high q, low q̇) = index 2·3 + 0
    assert xi[6, 0] == pytest.approx(1.0) and xi[:, 0].argmax() == 6


finite = st.floats(min_value=-1e8, max_value=1e8, allow_nan=False, allow_infinity=False)


@settings(max_examples=200, deadline=None, derandomize=True)
@given(st.lists(finite, min_size=4, max_size=4), st.lists(st.floats(0.01, 10.0), min_size=4, max_size=4))
def test_the_basis_is_finite_normalized_and_exact_wherever_the_plain_form_is(x, widths):
    D12 = d12()
    rule_base = RuleBase("full-state", 2)
    x, widths = np.array(x), np.array(widths)
    xi = _basis(rule_base, x[:2], x[2:], D12["fuzzy_centres"], widths)
    assert np.all(np.isfinite(xi)) and np.all(xi >= 0) and np.allclose(xi.sum(axis=0), 1.0, rtol=0, atol=1e-12)
    memberships = np.exp(-(((x[:, None] - D12["fuzzy_centres"].reshape(4, 3)) / widths[:, None]) ** 2))
    firing = np.einsum("a,b,c,d->abcd", *memberships).reshape(-1)
    if firing.sum() > 1e-200:  # the plain form is representable: the shifted one equals it
        # ξ goes down to 1e-166, so no 1e-12 floor; underflow costs the plain form ≤ 2.2e-308 / 1e-200 < 1e-100
        assert np.allclose(np.sort(xi[:, 0]), np.sort(firing / firing.sum()), rtol=1e-9, atol=1e-100)
