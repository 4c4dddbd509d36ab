from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from flexjoint_ros.core.model import QuanserParams, physical_state_space
from flexjoint_ros.core.plant import Disturbance, PlantSimulator, quantize
from flexjoint_ros.errors import ParameterError

TS = 1e-3
A, B = physical_state_space(QuanserParams())


def test_one_step_with_disturbance_matches_a_tight_ode_solution():
    d = Disturbance(2.0, 3.0)
    sim = PlantSimulator(A, B, sample_time=TS, disturbance=d, counts_per_rev=None, voltage_limit=None)
    s0 = np.array([0.1, 0.01, -0.2, 0.4])
    sim.reset(s0, t0=0.37)
    sim.step(1.5)
    # the reference's disturbance written out, not the package's: 2 sin(2 pi 3 t) volts
    sol = solve_ivp(
        lambda t, x: A @ x + B * (1.5 + 2.0 * math.sin(6.0 * math.pi * t)),
        (0.37, 0.37 + TS), s0, method="DOP853", rtol=1e-12, atol=1e-14,
    )  # fmt: skip
    np.testing.assert_allclose(sim.x, sol.y[:, -1], rtol=1e-9, atol=1e-12)


def test_many_steps_keep_the_disturbance_in_phase():
    d = Disturbance(2.0, 1 / (2 * math.pi))
    sim = PlantSimulator(A, B, sample_time=TS, disturbance=d, counts_per_rev=None, voltage_limit=None)
    for _ in range(2000):
        sim.step(0.0)
    # the paper's d(t) = 2 sin t, written out
    sol = solve_ivp(
        lambda t, x: A @ x + B * 2.0 * math.sin(t), (0, 2.0), np.zeros(4), method="DOP853", rtol=1e-12, atol=1e-14
    )
    np.testing.assert_allclose(sim.x, sol.y[:, -1], rtol=1e-8, atol=1e-10)
    assert sim.t == pytest.approx(2.0, abs=1e-12)


def test_voltage_beyond_the_limit_is_saturated_and_counted():
    sim = PlantSimulator(A, B, sample_time=TS, voltage_limit=10.0)
    applied = [float(sim.step(v)) for v in (3.0, 25.0, -11.0, 10.0)]
    assert applied == [3.0, 10.0, -10.0, 10.0]
    assert sim.saturated == 2


def test_encoders_read_multiples_of_the_resolution():
    sim = PlantSimulator(A, B, sample_time=TS, counts_per_rev=4096, x0=[0.123456, -0.0101, 0, 0])
    counts = sim.measure() / (2 * math.pi / 4096)
    np.testing.assert_allclose(counts, np.round(counts), atol=1e-9)
    np.testing.assert_array_less(np.abs(sim.measure() - sim.x[:2]), math.pi / 4096 + 1e-15)


def test_quantize_rounds_to_the_nearest_count():
    res = 2 * math.pi / 8192
    assert quantize(2.4 * res, 8192) == pytest.approx(2 * res)
    assert quantize(-2.6 * res, 8192) == pytest.approx(-3 * res)


def test_a_batch_of_n_plants_equals_n_single_plants():
    rng = np.random.default_rng(7)
    scales = [0.8, 1.0, 1.3]
    As, Bs = zip(*(physical_state_space(QuanserParams().scaled(Ks=s)) for s in scales))
    batch = PlantSimulator(np.array(As), np.array(Bs), sample_time=TS, batch=3, disturbance=Disturbance(1.0, 0.5))
    singles = [PlantSimulator(a, b, sample_time=TS, disturbance=Disturbance(1.0, 0.5)) for a, b in zip(As, Bs)]
    for _ in range(300):
        v = rng.normal(size=3) * 8
        batch.step(v)
        for i, s in enumerate(singles):
            s.step(v[i])
    for i, s in enumerate(singles):
        np.testing.assert_allclose(batch.x[i], s.x, rtol=1e-12, atol=1e-15)
        np.testing.assert_array_equal(batch.measure()[i], s.measure())
        assert batch.saturated[i] == s.saturated


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"sample_time": 0.0}, "sample_time must be > 0 s"),
        ({"sample_time": TS, "voltage_limit": -1.0}, "voltage_limit must be > 0 V"),
        ({"sample_time": TS, "counts_per_rev": 100.5}, "counts_per_rev must be an integer >= 4"),
    ],
)
def test_bad_plant_settings_are_refused(kwargs, match):
    with pytest.raises(ParameterError, match=match):
        PlantSimulator(A, B, **kwargs)


def test_negative_disturbance_frequency_is_refused():
    with pytest.raises(ParameterError, match="disturbance frequency_hz must be finite and >= 0"):
        Disturbance(1.0, -2.0)


def test_piecewise_voltage_over_substeps_equals_stepping_at_the_finer_rate():
    d = Disturbance(2.0, 3.0)
    fine = PlantSimulator(A, B, sample_time=TS / 10, disturbance=d, counts_per_rev=None, voltage_limit=10.0)
    coarse = PlantSimulator(A, B, sample_time=TS, disturbance=d, counts_per_rev=None, voltage_limit=10.0, substeps=10)
    rng = np.random.default_rng(5)
    for _ in range(50):
        v = rng.normal(size=10) * 6
        for vi in v:
            fine.step(vi)
        coarse.step(v)
        np.testing.assert_allclose(coarse.x, fine.x, rtol=1e-9, atol=1e-12)
    assert coarse.t == pytest.approx(fine.t)


def test_a_held_voltage_with_substeps_equals_one_whole_step():
    a = PlantSimulator(A, B, sample_time=TS, counts_per_rev=None, substeps=4)
    b = PlantSimulator(A, B, sample_time=TS, counts_per_rev=None)
    a.step([1.5] * 4)
    b.step(1.5)
    np.testing.assert_allclose(a.x, b.x, rtol=1e-12, atol=1e-15)
