"""The model-based observer (velocity_source 'observer'), against answers computed here."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg

from flexjoint_ros.core.model import QuanserParams, physical_state_space
from flexjoint_ros.core.observer import KalmanObserver
from flexjoint_ros.errors import ParameterError

TS = 1e-3
NOMINAL = QuanserParams()


def exact_step(A, B, h):
    """ZOH over h, written out here: expm of [[A, B], [0, 0]] (scipy, not the package's)."""
    n = len(B)
    M = np.zeros((n + 1, n + 1))
    M[:n, :n], M[:n, n] = A, B
    E = scipy.linalg.expm(M * h)
    return E[:n, :n], E[:n, n]


def nominal_run(steps, volts, disturbance, *, counts=4096):
    """The nominal joint under volts(i) + disturbance, held per sample; the encoders quantised."""
    A, B = physical_state_space(NOMINAL)
    Ad, Bd = exact_step(A, B, TS)
    x, q = np.zeros(4), 2 * math.pi / counts
    xs, ys = [], []
    for i in range(steps):
        xs.append(x.copy())
        ys.append(np.round(x[:2] / q) * q)
        x = Ad @ x + Bd * (volts(i) + disturbance)
    return np.array(xs), np.array(ys)


def test_the_observer_finds_the_velocities_and_a_constant_input_disturbance_from_quantised_angles():
    volts = lambda i: 1.5 * math.sin(2 * math.pi * 0.5 * i * TS)  # noqa: E731
    xs, ys = nominal_run(3000, volts, 1.2)
    obs = KalmanObserver(NOMINAL, sample_time=TS, command_latency=0.0)
    obs.reset(ys[0], 0.0)
    est = []
    for i in range(1, 3000):
        obs.applied(volts(i - 1), (i - 1) * TS)  # held over [i-1, i)
        obs.correct(ys[i], i * TS)
        est.append(obs.x.copy())
    est = np.array(est)
    late = slice(1000, None)  # after 1 s
    assert abs(np.mean(est[late, 4]) - 1.2) < 0.05  # V: unbiased
    assert np.abs(est[late, 4] - 1.2).max() < 0.6  # and within a count's worth of innovation
    for j in (2, 3):  # theta_dot, alpha_dot: far inside one count per sample (1.5 rad/s)
        err = np.abs(est[late, j] - xs[1:][late, j])
        assert err.max() < 0.25, (j, err.max())


@pytest.mark.slow
def test_the_filtered_derivative_is_noisier_than_the_observer_on_the_same_readings():
    from flexjoint_ros.core.filters import PhaseEstimator

    volts = lambda i: 1.5 * math.sin(2 * math.pi * 0.5 * i * TS)  # noqa: E731
    xs, ys = nominal_run(3000, volts, 0.0)
    obs, filt = KalmanObserver(NOMINAL, sample_time=TS, command_latency=0.0), PhaseEstimator(NOMINAL, sample_time=TS)
    obs.reset(ys[0], 0.0)
    filt.reset(ys[0])
    z_true = xs @ filt.T.T
    e_obs, e_filt = [], []
    for i in range(1, 3000):
        obs.applied(volts(i - 1), (i - 1) * TS)
        e_obs.append(obs.step(ys[i], i * TS, i * TS)[3] - z_true[i, 3])
        e_filt.append(filt.step(ys[i])[3] - z_true[i, 3])
    rms = lambda e: float(np.sqrt(np.mean(np.square(e[1000:]))))  # noqa: E731
    assert rms(e_obs) < 0.85 * rms(e_filt), (rms(e_obs), rms(e_filt))  # z4, the jerk the law feeds back


def test_the_prediction_is_the_exact_response_to_the_commands_in_flight():
    A, B = physical_state_space(NOMINAL)
    obs = KalmanObserver(NOMINAL, sample_time=TS, command_latency=0.0015)
    obs.reset([0.1, -0.02], 0.0, velocity=[0.5, -0.3])
    obs.x[4] = 0.4  # a disturbance estimate: it acts with the voltage
    obs.applied(2.0, -0.01)  # lands at -0.0085: held at t = 0
    obs.applied(-1.0, 0.0003)  # lands at 0.0018
    # stamped at 0, handled 0.7 ms later: the typical age is 0.7 ms, the command path 1.5 ms
    z = obs.step(obs.x[:2].copy(), 0.0, 0.0007)
    x = np.array([0.1, -0.02, 0.5, -0.3])
    # by hand: 2 V (+0.4) until 1.8 ms, then -1 V (+0.4) to 0.7 + 1.5 = 2.2 ms
    Ad, Bd = exact_step(A, B, 0.0018)
    x1 = Ad @ x + Bd * 2.4
    Ad, Bd = exact_step(A, B, 0.0004)
    x2 = Ad @ x1 + Bd * (-0.6)
    np.testing.assert_allclose(z, x2 @ obs.T.T, rtol=1e-9, atol=1e-9)


def test_a_sample_that_never_arrived_is_predicted_over_not_corrected_on():
    obs = KalmanObserver(NOMINAL, sample_time=TS, command_latency=0.0)
    obs.reset([0.0, 0.0], 0.0)
    obs.applied(3.0, 0.0)
    obs.predict(0.002)
    A, B = physical_state_space(NOMINAL)
    _, Bd = exact_step(A, B, 0.002)
    np.testing.assert_allclose(obs.x[:4], Bd * 3.0, rtol=1e-9, atol=1e-12)


def test_observer_settings_out_of_range_are_refused_by_name():
    with pytest.raises(ParameterError, match="command_latency"):
        KalmanObserver(NOMINAL, sample_time=TS, command_latency=0.5)
    with pytest.raises(ParameterError, match="disturbance_rate"):
        KalmanObserver(NOMINAL, sample_time=TS, disturbance_rate=-1.0)
    with pytest.raises(ParameterError, match=r"velocity_source='kalman'"):
        from flexjoint_ros.parameters import ControllerConfig

        ControllerConfig.from_params({"velocity_source": "kalman"})


def test_every_segment_up_to_two_samples_is_made_when_the_observer_is_built_and_is_the_exact_step(monkeypatch):
    """Made lazily, each new interval between two command landings cost a 6 x 6 exponential (63 us),
    at nearly every sample of a jittery start. The table of 10 us steps up to 2 samples is made as
    exp(M h)^n at construction; each entry is the exact ZOH step (scipy's expm, written out here)."""
    import flexjoint_ros.core.observer as observer

    o = KalmanObserver(NOMINAL, sample_time=TS)
    A, B = physical_state_space(NOMINAL)
    Ax = np.zeros((5, 5))  # x = [s, d], x_dot = A s + B (u + d)
    Ax[:4, :4], Ax[:4, 4] = A, B
    Bx = np.append(B, 0.0)

    def extended_step(h):
        return exact_step(Ax, Bx, h)

    for n in (1, 37, 99, 100, 101, 200):
        Ad, Bd = o._segment(n * 1e-5)
        want_A, want_B = extended_step(n * 1e-5)
        np.testing.assert_allclose(Ad, want_A, rtol=0, atol=1e-12 * np.max(np.abs(want_A)))
        np.testing.assert_allclose(Bd, want_B, rtol=0, atol=1e-12 * np.max(np.abs(want_B)))
    made: list[float] = []

    def zoh(A, B, h):
        made.append(h)
        return extended_step(h)

    monkeypatch.setattr(observer, "_zoh", zoh)
    rng = np.random.default_rng(3)
    o.reset([0.0, 0.0], 0.0)
    t = 0.0
    for _ in range(500):  # samples at jittered intervals, commands landing at jittered times
        t += TS * int(rng.integers(1, 3))
        o.applied(float(rng.normal()), t + rng.uniform(0.0, 0.8e-3))
        o.step([0.0, 0.0], t, t + rng.uniform(0.0, 0.4e-3))
    assert made == []  # no exponential made at a sample
