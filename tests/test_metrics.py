"""Run figures on synthetic records with hand-computed answers."""

from __future__ import annotations

import numpy as np

from fdo_pin.metrics import summarize


def _signals(t, error, tau, td=None, omega=None):
    """A record; ``omega`` only when the run had an observer (as the simulator records it)."""
    zeros = np.zeros_like(error)
    signals = {"q": error, "q_ref": zeros, "tau": tau, "tau_command": tau, "td": zeros if td is None else td}
    return signals if omega is None else {**signals, "omega": omega}


def test_figures_against_hand_computed_values():
    t = np.arange(3001) * 1e-3
    error = np.where(t >= 1.0, 0.01, 0.5)[:, None] * np.ones((1, 2))
    error[2000] = 0.2  # right at an edge: counts after 1 s but not as steady
    tau = np.tile([1.0, -1.0], (t.size, 1))
    tau[::2] *= 3.0  # alternating 3, 1: a pure chatter of amplitude 1
    summary = summarize(t, _signals(t, error, tau, td=np.ones_like(error), omega=0.9 * np.ones_like(error)),
                        dt=1e-3, duration=3.0, edges=[2.0], rms_start=1.0, rms_samples=None,
                        effort_limit=np.array([2.0, 5.0]))
    assert np.allclose(summary["max_abs_error_after_1s"], 0.2)
    assert np.allclose(summary["max_abs_error_steady"], 0.01)
    expected_rms = np.sqrt(((t >= 1).sum() - 1) * 0.01**2 + 0.2**2) / np.sqrt((t >= 1).sum())
    assert np.allclose(summary["rms"], expected_rms)
    assert np.allclose(summary["disturbance_estimation_rms"], 0.1)
    assert np.allclose(summary["disturbance_rms"], 1.0)
    assert np.allclose(summary["torque_total_variation"], [2.0 * 2000, 2.0 * 2000])
    assert 0.9 < summary["torque_hf_rms"][0] < 1.1  # |τ − moving average| ≈ 1 N·m
    assert np.isclose(summary["saturated_fraction"], 0.5, atol=1e-3)  # 3 N·m > 2 N·m on joint 1


def test_paper_rms_window_interpolates_641_samples():
    t = np.arange(10001) * 1e-3
    error = np.stack([t, 2 * t], axis=1)  # linear, so interpolation is exact
    summary = summarize(t, _signals(t, error, np.zeros_like(error)), dt=1e-3, duration=10.0, edges=[],
                        rms_start=2.0, rms_samples=641, effort_limit=np.array([1.0, 1.0]))
    grid = np.linspace(2, 10, 641)
    assert np.allclose(summary["rms"], [np.sqrt(np.mean(grid**2)), 2 * np.sqrt(np.mean(grid**2))], rtol=1e-13)
    assert summary["disturbance_estimation_rms"] is None


def test_a_run_shorter_than_one_second_gives_none_not_a_crash():
    t = np.arange(501) * 1e-3
    error = np.zeros((t.size, 2))
    summary = summarize(t, _signals(t, error, error), dt=1e-3, duration=0.5, edges=[], rms_start=2.0,
                        rms_samples=641, effort_limit=np.ones(2))
    assert summary["rms"] == [None, None] and summary["max_abs_error_after_1s"] == [None, None]
