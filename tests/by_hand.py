"""The paper's equations in plain numpy (docs/method.md), written apart from fdo_pin, for the tests to
compare the CasADi steps against; Pinocchio supplies the nominal M0, C0 q̇ + G0, G0 and f0 + b0 u."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pinocchio as pin


def spow(x, a):
    """``x^[a] = sgn(x)|x|^a``."""
    return np.sign(x) * np.abs(x) ** a


def nominal_terms(robot, q, v):
    """``(M0, C0 q̇ + G0, G0)`` at ``(q, q̇)`` from Pinocchio (M0 symmetrized from its upper triangle)."""
    model, data = robot.model, robot.model.createData()
    mass_matrix = pin.crba(model, data, q)
    mass_matrix = np.triu(mass_matrix) + np.triu(mass_matrix, 1).T
    gravity = pin.computeGeneralizedGravity(model, data, q).copy()
    return mass_matrix, pin.nonLinearEffects(model, data, q, v).copy(), gravity


def declared_friction(p, v_ref):
    """The declared friction fed forward at the reference speed, ``D̂ = η̂_v q̇_ref + μ̂_c tanh(q̇_ref/v_s)``,
    v_s = 0.01 rad/s (D7)."""
    return p["friction_viscous"] * v_ref + p["friction_coulomb"] * np.tanh(v_ref / 0.01)


def nominal_acceleration(robot, q, v, tau, friction=0.0):
    """``f0 + b0 u = M0⁻¹(u − C0 q̇ − G0 − D̂)`` (eq. 4 with the declared friction D̂) by Pinocchio's ABA."""
    return pin.aba(robot.model, robot.model.createData(), q, v, tau - friction).copy()


def fuzzy_basis(kind, q, v, centres, widths):
    """Ξ (R×n) by hand: Gaussian sets, product inference, normalization (eq. 6)."""
    n = q.size
    x = np.concatenate([q, v])
    memberships = np.exp(-(((x[:, None] - centres.reshape(2 * n, -1)) / widths[:, None]) ** 2))

    def product(rows):
        firing = np.ones(1)
        for row in rows:
            firing = np.outer(firing, row).reshape(-1)
        return firing / firing.sum()

    if kind == "full-state":
        column = product(memberships)
        return np.tile(column[:, None], (1, n))
    return np.stack([product([memberships[i], memberships[n + i]]) for i in range(n)], axis=1)


def fdo_weights(p, kind, q, v, q_ref, v_ref, mu, weights):
    """Eq. 12 with the newest innovation, then D10: ``(ς, Ξ, Ŵ_{k+1}, Ω_k = Ŵ_{k+1}ᵀ ξ)``; Ξ on the reference
    (q_ref, q̇_ref) where ``basis_on_reference`` is 1, on the measured (q, q̇) as eq. 6 prints it where 0; the
    rate divided by ‖ξ_i‖² where ``normalized_adaptation`` is 1."""
    on_reference = p["basis_on_reference"][0] == 1
    basis = fuzzy_basis(kind, *((q_ref, v_ref) if on_reference else (q, v)), p["fuzzy_centres"], p["fuzzy_widths"])
    varsigma = v - mu
    energy = np.sum(basis**2, axis=0) if p["normalized_adaptation"][0] == 1 else 1.0
    weights_next = weights + p["control_period"] * p["eta"] * basis * varsigma[None, :] / energy
    norms = np.linalg.norm(weights_next, axis=0)
    weights_next = weights_next * np.minimum(1, p["weight_bound"] / norms)[None, :]
    return varsigma, basis, weights_next, (weights_next * basis).sum(axis=0)


def fdo_mu_next(p, mu, varsigma, acceleration, omega):
    """Eq. 7 (D8), forward Euler: ``μ_{k+1} = μ_k + h (σ ς + f0 + b0 u + Ω)``."""
    return mu + p["control_period"] * (p["sigma"] * varsigma + acceleration + omega)


def ndo_by_hand(p, z, v, acceleration):
    """D21, forward Euler: ``(T̂ = z + L q̇, z_{k+1} = z + h(−L T̂ − L (f0 + b0 u)))``."""
    gain = p["ndo_gain"]
    estimate = z + gain * v
    return estimate, z + p["control_period"] * (-gain * estimate - gain * acceleration)


def feng_u1(p, mass_matrix, e_dot):
    """D17: ``u1 = −(α/β) M0 C1⁻¹ ė^[2−β/α]``."""
    ratio = p["exp_beta"][0] / p["exp_alpha"][0]
    return -mass_matrix @ (spow(e_dot, 2 - ratio) / p["c1"]) / ratio


def feng_by_hand(p, mass_matrix, e, e_dot, norm):
    """D17, D18: ``(s, u1, u2)`` with ``‖A‖`` the matrix norm ``norm`` (2 = spectral, "fro")."""
    ratio = p["exp_beta"][0] / p["exp_alpha"][0]
    s = e + p["c1"] * spow(e_dot, ratio)
    u1 = feng_u1(p, mass_matrix, e_dot)
    a_matrix = np.diag(p["c1"] * np.abs(e_dot) ** (ratio - 1)) @ np.linalg.inv(mass_matrix)
    w = a_matrix.T @ s
    u2 = -p["gamma"][0] * w * np.linalg.norm(s) * np.linalg.norm(a_matrix, norm) / (w @ w)
    return s, u1, u2


def largest_scale_by_hand(start, rate, limit):
    """The largest λ in [0, 1] with |start + λ rate| ≤ L on every joint whose |start| ≤ L."""
    scale = 1.0
    for x, r, bound in zip(start, rate, limit):
        if abs(x) <= bound and r != 0:
            scale = min(scale, (bound - np.sign(r) * x) / abs(r))
    return max(scale, 0.0)


def directional_by_hand(feedforward, feedback, limit):
    """``ff + λ* fb`` with λ* the largest scale within every limit, then a clip."""
    return np.clip(feedforward + largest_scale_by_hand(feedforward, feedback, limit) * feedback, -limit, limit)


def priority_by_hand(feedforward, feedback, limit, mass_matrix):
    """The priority saturation from M0's blocks: S (``|ff + fb| > L``) gets ``ff + λ* fb``; U's
    acceleration ``λ a*_U`` with S's torques fixed gives ``a_S = M_SS⁻¹(c_S − M_SU a_U)``,
    ``c_U = M_US a_S + M_UU a_U``; λ is the largest in [λ*, 1] keeping U within L; then a clip."""
    directional = directional_by_hand(feedforward, feedback, limit)
    over = np.abs(feedforward + feedback) > limit
    if not np.any(over) or np.all(over):
        return directional
    scale_star = largest_scale_by_hand(feedforward, feedback, limit)
    s, u = np.where(over)[0], np.where(~over)[0]
    asked = np.linalg.solve(mass_matrix, feedback)

    def correction(scale):
        a_u = scale * asked[u]
        a_s = np.linalg.solve(mass_matrix[np.ix_(s, s)], scale_star * feedback[s] - mass_matrix[np.ix_(s, u)] @ a_u)
        return mass_matrix[np.ix_(u, s)] @ a_s + mass_matrix[np.ix_(u, u)] @ a_u

    start, rate = correction(scale_star) + feedforward[u], correction(1.0) - correction(0.0)
    scale = scale_star + min(1.0 - scale_star, largest_scale_by_hand(start, rate, limit[u]))
    tau = directional.copy()
    tau[u] = np.clip(feedforward[u] + correction(scale), -limit[u], limit[u])
    return tau


def numeric(expression, *symbols):
    """A CasADi expression of ``symbols`` as a numpy function (for testing one helper by itself)."""
    function = ca.Function("f", list(symbols), [expression])
    return lambda *values: np.asarray(function.call(list(values))[0], dtype=float).ravel()


def assert_values(actual, expected, rtol=1e-12):
    """``actual`` (name -> array) has exactly the names of ``expected`` and, name by name, its values."""
    assert sorted(actual) == sorted(expected)
    for name, values in expected.items():
        assert np.asarray(actual[name]).shape == np.shape(values), name
        assert np.allclose(actual[name], values, rtol=rtol, atol=0), (name, actual[name], values)
