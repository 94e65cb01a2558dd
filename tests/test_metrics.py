"""Run figures on synthetic records with hand-computed answers."""

from __future__ import annotations

import numpy as np
import pytest

from fdo_pin.sim.metrics import run_verdict, summarize, tracking_tolerance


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
    assert np.allclose(summary["rms"], [np.sqrt(np.mean(grid**2)), 2 * np.sqrt(np.mean(grid**2))], rtol=1e-13, atol=0)
    assert summary["disturbance_estimation_rms"] is None


def test_a_run_shorter_than_one_second_gives_none_not_a_crash():
    t = np.arange(501) * 1e-3
    error = np.zeros((t.size, 2))
    summary = summarize(t, _signals(t, error, error), dt=1e-3, duration=0.5, edges=[], rms_start=2.0,
                        rms_samples=641, effort_limit=np.ones(2))
    assert summary["rms"] == [None, None] and summary["max_abs_error_after_1s"] == [None, None]


FIGURES = ["disturbance_estimation_rms", "disturbance_rms", "max_abs_error_after_1s", "max_abs_error_steady", "rms",
           "saturated_fraction", "torque_hf_rms", "torque_total_variation"]


def test_the_settled_and_edge_windows_take_times_that_are_the_instant_up_to_rounding():
    """t ≥ 1 s, and the steady samples outside [2 s, 2.02 s) after the edge at 2 s, where a time stands for an
    instant up to rounding (one ulp below 1 s is settled; one ulp below 2.02 s is outside the window)."""
    t = np.array([0.5, 1 - 1e-9, np.nextafter(1.0, 0), 1.0, 1.2, 2 - 1e-9, np.nextafter(2.0, 0), 2.0, 2.01,
                  np.nextafter(2.02, 0), 2.02, 2.5])
    error = np.array([
        [9.0, 9.0, 0.9, 0.6, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1],  # the settled maximum: one ulp below 1 s
        [9.0, 9.0, 0.1, 0.1, 0.1, 0.3, 0.5, 0.5, 0.5, 0.4, 0.35, 0.1],  # the steady maximum: one ulp below 2.02 s
    ]).T
    summary = summarize(t, _signals(t, error, np.zeros_like(error)), dt=0.01, duration=2.5, edges=[2.0], rms_start=1.0,
                        rms_samples=None, effort_limit=np.ones(2))
    assert summary["max_abs_error_after_1s"] == [0.9, 0.5]
    assert summary["max_abs_error_steady"] == [0.9, 0.4]
    assert np.allclose(summary["rms"], np.sqrt(np.mean(error[2:] ** 2, axis=0)), rtol=1e-14, atol=0)  # all from 1 s
    assert sorted(summary) == FIGURES and summary["disturbance_rms"] is None


def test_chatter_is_measured_against_a_three_sample_average_at_a_10_ms_period():
    """20 ms at dt = 10 ms is a window of 3 samples (odd, at least 3), padded with the end values: a 3, 1, 3, …
    torque deviates from its centred average (7/3 or 5/3) by 4/3, except the last sample, whose window repeats it
    (1, 3, 3): 2/3; a constant torque deviates by nothing, to the last sample."""
    t = np.arange(301) * 0.01
    alternating = np.where(np.arange(t.size) % 2 == 0, 3.0, 1.0)
    tau = np.stack([alternating, np.full(t.size, -3.0), np.full(t.size, 5.0)], axis=1)
    q_ref = np.stack([np.sin(t), np.cos(t), t], axis=1)
    signals = {**_signals(t, q_ref + 0.01, tau), "q_ref": q_ref}
    summary = summarize(t, signals, dt=0.01, duration=3.0, edges=[], rms_start=1.0, rms_samples=None,
                        effort_limit=np.array([3.0, 3.0, 5.0]))
    chatter = np.sqrt((200 * (4 / 3) ** 2 + (2 / 3) ** 2) / 201)  # the 201 samples from 1 s to 3 s
    assert np.allclose(summary["torque_hf_rms"], [chatter, 0.0, 0.0], rtol=1e-12, atol=1e-12)
    assert summary["saturated_fraction"] == 0.0  # a command exactly at its limit is not beyond it
    assert np.allclose(summary["max_abs_error_after_1s"], 0.01, rtol=1e-9, atol=0)  # e = q − q_ref


def test_the_estimation_error_leaves_out_the_first_second_and_the_200_ms_after_each_edge():
    t = np.arange(3001) * 1e-3
    td = np.ones((t.size, 2))
    omega = np.where(t < 1.0, -5.0, np.where((t >= 2.0) & (t < 2.2), 0.0, 0.9))[:, None] * np.ones((1, 2))
    summary = summarize(t, _signals(t, np.zeros_like(td), np.zeros_like(td), td=td, omega=omega), dt=1e-3, duration=3.0,
                        edges=[2.0], rms_start=1.0, rms_samples=None, effort_limit=np.ones(2))
    assert np.allclose(summary["disturbance_estimation_rms"], 0.1, rtol=1e-12, atol=0)
    assert np.allclose(summary["disturbance_rms"], 1.0, rtol=1e-12, atol=0)


def test_a_run_that_ends_at_the_rms_start_gives_the_error_there():
    t = np.arange(2001) * 1e-3
    error = np.stack([3 * t, -t], axis=1)
    summary = summarize(t, _signals(t, error, np.zeros_like(error)), dt=1e-3, duration=2.0, edges=[], rms_start=2.0,
                        rms_samples=641, effort_limit=np.ones(2))
    assert np.allclose(summary["rms"], [6.0, 2.0], rtol=1e-12, atol=0)  # 641 samples, all at t = 2 s


def test_the_windows_include_a_sample_at_their_rounding_tolerance_and_not_one_ulp_before_it():
    """A time within 10⁻¹² s below an instant is that instant, exactly 10⁻¹² s below included: the sample at
    1 s − 10⁻¹² is settled and the one an ulp before it is not; at 2 s − 10⁻¹² the edge window has begun (an ulp
    before, the sample is steady); at 2.02 s − 10⁻¹² it has ended (an ulp before, the sample is in it)."""
    def at(instant):
        return instant - 1e-12, np.nextafter(instant - 1e-12, 0)

    one, before_one = at(1.0)
    edge, before_edge = at(2.0)
    end, before_end = at(2.0 + 0.02)
    t = np.array([0.5, before_one, one, 1.2, before_edge, edge, 2.01, before_end, end, 2.5])
    error = np.array([
        [9.0, 9.0, 0.9, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1],  # the settled maximum: the sample at 1 s − 10⁻¹²
        [9.0, 9.0, 0.1, 0.1, 0.3, 0.8, 0.8, 0.8, 0.4, 0.1],  # steady: 0.3 before the window, 0.4 after it
    ]).T
    summary = summarize(t, _signals(t, error, np.zeros_like(error)), dt=0.01, duration=2.5, edges=[2.0], rms_start=1.0,
                        rms_samples=None, effort_limit=np.ones(2))
    assert summary["max_abs_error_after_1s"] == [0.9, 0.8]
    assert summary["max_abs_error_steady"] == [0.9, 0.4]
    assert summary["rms"] == np.sqrt(np.mean(error[2:] ** 2, axis=0)).tolist()  # every sample from 1 s − 10⁻¹²


def test_the_tracking_tolerance_is_5_mrad_at_1_ms_and_scales_with_the_period_squared():
    assert tracking_tolerance(1e-3) == 5e-3 and tracking_tolerance(2e-3) == pytest.approx(20e-3, rel=1e-15)
    assert tracking_tolerance(0.5e-3) == pytest.approx(1.25e-3, rel=1e-15)


def _verdict(error, dt=1e-3, t=None):
    """The verdict of a record with ``q − q_ref = error`` about a reference away from zero."""
    error = np.asarray(error, dtype=float)
    t = np.arange(len(error)) * 0.25 if t is None else np.asarray(t)
    q_ref = np.full_like(error, 2.0)
    return run_verdict(t, {"q": q_ref + error, "q_ref": q_ref}, dt, ["a", "b"][:error.shape[1]])


def test_held_missed_and_diverged_by_hand():
    """Samples every 0.25 s; the window starts at 1 s (the fifth sample); tolerance 5 mrad at 1 ms."""
    assert _verdict([[9e-1, 0.0], [0.5, 0.0], [0.1, 0], [0.1, 0], [5e-3, -5e-3], [0.0, 0.0]]) == {
        "verdict": "held", "tolerance": 5e-3, "diverged": None}  # at the tolerance is within it; before 1 s is free
    assert _verdict([[0.0, 0.0]] * 4 + [[0.0, -5.001e-3], [0.0, 0.0]])["verdict"] == "missed"
    assert _verdict([[0.0, 0.0]] * 4 + [[1.0, -1.0]])["verdict"] == "missed"  # 1 rad is not beyond 1 rad
    diverged = _verdict([[1.5, 0.0], [0.5, 0.2], [0.2, 2.0], [1.2, 3.0], [2.5, 4.0], [3.0, 5.0]])
    # the excursion that reaches into the window began at 0.5 s (joint b beyond 1 rad first, at 2 rad there);
    # the one at 0 s ended before the window
    assert diverged == {"verdict": "diverged", "tolerance": 5e-3, "diverged": {"joint": "b", "t": 0.5, "error": 2.0}}
    from_start = _verdict([[-1.5, 0.0], [1.2, 0.0], [1.1, 0.0], [1.3, 0.0], [2.0, 0.0]])
    assert from_start["diverged"] == {"joint": "a", "t": 0.0, "error": 1.5}  # beyond 1 rad from the first sample
    left_and_back = _verdict([[0.0, 0.0]] * 4 + [[0.0, 0.0], [0.0, 1.1], [0.0, 0.0]])
    assert left_and_back["diverged"] == {"joint": "b", "t": 1.25, "error": 1.1}


def test_a_run_shorter_than_the_window_is_judged_on_every_sample():
    assert _verdict([[0.0, 0.0], [4e-3, 0.0]])["verdict"] == "held"
    assert _verdict([[0.0, 0.0], [6e-3, 0.0]])["verdict"] == "missed"
    assert _verdict([[0.0, 0.0], [0.0, 1.5]])["diverged"] == {"joint": "b", "t": 0.25, "error": 1.5}


def test_the_window_starts_at_its_rounding_tolerance_and_one_sample_in_it_is_judged():
    one = 1.0 - 1e-12  # the sample that stands for 1 s: judged; an ulp before it: not
    assert _verdict([[0.0], [0.5], [6e-3]], t=[0.0, np.nextafter(one, 0), one])["verdict"] == "missed"
    assert _verdict([[0.0], [0.5], [4e-3]], t=[0.0, np.nextafter(one, 0), one])["verdict"] == "held"
    assert _verdict([[6e-3], [0.0]], t=[np.nextafter(one, 0), one])["verdict"] == "held"
