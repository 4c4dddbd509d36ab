"""The limited law against answers computed another way.

A 1.5 V amplifier against the paper's 2 sin t disturbance saturates for a
large part of every half period, so each anti-wind-up mode is exercised, not
just present. Two independent answers:

* the continuous loop, written out here from the paper's equations (the
  brief's restored signs) and each mode's rule, integrated by scipy's
  ``solve_ivp`` at tight tolerance: the package's sampled loop must converge to
  it as Ts -> 0, at first order (forward Euler for zeta and the integral, ZOH);
* the back-calculation invariant: with it, ``sigma_dot = b'b (e + u_n) - k sigma``
  whether or not the amplifier saturates, so (the true plant being the nominal
  one, e = d) sigma and the disturbance estimate follow the *unlimited* loop's
  to within the sampling error, where ``none`` winds its integral up.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from flexjoint_ros.core.command import Command
from flexjoint_ros.core.controller import ANTI_WINDUP, Gains
from flexjoint_ros.core.model import PAPER_PLANT, PAPER_REFERENCE
from flexjoint_ros.core.plant import Disturbance
from flexjoint_ros.core.sampled import SampledScenario, simulate_sampled

K, TAU, LIMIT, DURATION = 5.0, 0.01, 1.5, 3.5
DIST = Disturbance(2.0, 1.0 / (2.0 * np.pi))  # the paper's d(t) = 2 sin t
BTB = PAPER_PLANT.b4**2
# A clipped-state switch makes the right-hand side discontinuous; with conditional
# integration the solution slides along the limit (Filippov), where DOP853 takes
# tiny steps: a looser tolerance keeps it to seconds, still 50x below the error measured.
RTOL = {"none": 1e-10, "back_calculation": 1e-10, "integral": 1e-8, "conditional": 1e-6}


def continuous_reference(mode: str, t_eval: np.ndarray) -> np.ndarray:
    """[z, z_m, zeta, integral] of the continuous limited loop at ``t_eval``."""
    A, B, b4 = PAPER_PLANT.A, PAPER_PLANT.B, PAPER_PLANT.b4
    am, bm4 = np.asarray(PAPER_REFERENCE.am), PAPER_REFERENCE.bm4
    L, M = (np.asarray(PAPER_PLANT.a) - am) / b4, bm4 / b4
    u_m = 1.0

    def f(t: float, x: np.ndarray) -> np.ndarray:
        z, z_m, zeta, integral = x[:4], x[4:8], x[8], x[9]
        sigma = b4 * z[3] + zeta  # eq. 9
        u_eq = -L @ z + M * u_m - K * sigma / BTB  # eq. 13
        u_n = -(sigma + K * integral) / (TAU * BTB)  # eq. 25
        u_raw = u_eq + u_n
        u = min(max(u_raw, -LIMIT), LIMIT)
        zeta_dot = -b4 * (am @ z) - b4 * bm4 * u_m  # eq. 10
        int_dot = sigma
        clipped = u != u_raw
        if mode == "back_calculation":
            zeta_dot += BTB * (u_raw - u)
        elif mode == "conditional" and clipped:
            zeta_dot = int_dot = 0.0
        elif mode == "integral" and clipped:
            int_dot = 0.0
        z_dot = A @ z + B * (u + 2.0 * np.sin(t))
        return np.concatenate([z_dot, PAPER_REFERENCE.A @ z_m + PAPER_REFERENCE.B * u_m, [zeta_dot, int_dot]])

    sol = solve_ivp(f, (0.0, t_eval[-1]), np.zeros(10), method="DOP853", t_eval=t_eval, rtol=RTOL[mode], atol=1e-12)
    assert sol.success, sol.message
    return sol.y.T


def sampled(mode: str, ts: float, *, limit: float | None = LIMIT, command: Command | None = None) -> dict:
    sc = SampledScenario(
        PAPER_PLANT,
        PAPER_REFERENCE,
        Gains(K, TAU, ts),
        duration=DURATION,
        true_phase=PAPER_PLANT,
        uncertainty=0.0,
        disturbance=DIST,
        voltage_limit=limit,
        anti_windup=mode,
        command=Command() if command is None else command,
    )
    res = simulate_sampled(sc, record=True)
    return {"time_at_limit": float(res.time_at_limit), **res.trajectories}


@pytest.mark.slow
@pytest.mark.parametrize("mode", ANTI_WINDUP)
def test_each_anti_windup_mode_converges_to_the_continuous_limited_loop_at_first_order(mode):
    sample_times = np.array([1e-3, 5e-4, 2.5e-4, 1.25e-4])
    t_eval = np.arange(round(DURATION / 1e-3)) * 1e-3  # every 1 ms, a sample of each Ts
    ref = continuous_reference(mode, t_eval)
    e_ref = ref[:, 0] - ref[:, 4]
    errors = []
    for ts in sample_times:
        run = sampled(mode, ts)
        assert run["time_at_limit"] > 0.3  # the scenario saturates, in every mode
        every = round(1e-3 / ts)
        e = (run["y"] - run["y_m"])[::every][: len(t_eval)]
        errors.append(np.max(np.abs(e - e_ref)))
    errors = np.array(errors)
    slope = np.polyfit(np.log(sample_times), np.log(errors), 1)[0]
    assert np.all(np.diff(errors) < 0), errors
    assert 0.75 < slope < 1.6, (slope, errors)
    # and close in absolute terms: the error is the sampling's, not a different law's
    assert errors[-1] < 1e-3 * np.max(np.abs(e_ref)) + 1e-4, errors


def test_back_calculation_keeps_sigma_and_the_estimate_on_the_unlimited_loops_path():
    # e = d here (true plant = nominal), so the invariant sigma_dot = b'b (d + u_n) - k sigma
    # does not depend on the limit: the estimate with the limit equals the one without,
    # up to the sampling error (first order: half at half the sample time).
    gaps = []
    for ts in (1e-3, 5e-4):
        free, limited = sampled("back_calculation", ts, limit=None), sampled("back_calculation", ts)
        assert limited["time_at_limit"] > 0.3
        gaps.append(np.max(np.abs(limited["e_hat"] - free["e_hat"])))
    assert gaps[0] < 2e-3  # V, against a 2 V disturbance and 1.5 V of room
    assert 1.8 < gaps[0] / gaps[1] < 2.2, gaps
    # without the correction the same scenario's estimate leaves the unlimited one by volts (1000x the gap above)
    free, none = sampled("none", 1e-3, limit=None), sampled("none", 1e-3)
    assert np.max(np.abs(none["e_hat"] - free["e_hat"])) > 1.0


def integral_of_sigma(run: dict) -> np.ndarray:
    # e_hat = -u_n = (sigma + k I) / (tau b'b)
    return (run["e_hat"] * TAU * BTB - run["sigma"]) / K


def test_the_integral_of_back_calculation_stays_bounded_where_none_winds_up():
    # u_m = 10 asks for a tip rate that needs about 2.9 V in steady state: past 1.5 V for good
    big = Command("step", 10.0)
    free = integral_of_sigma(sampled("back_calculation", 1e-3, limit=None, command=big))
    bounded = integral_of_sigma(sampled("back_calculation", 1e-3, command=big))
    wound = integral_of_sigma(sampled("none", 1e-3, command=big))
    half = len(wound) // 2
    # none: the integral grows with the time spent at the limit, past 10x the unlimited loop's
    assert np.max(np.abs(wound)) > 10 * np.max(np.abs(free))
    assert np.max(np.abs(wound[half:])) > 2 * np.max(np.abs(wound[:half]))
    # back-calculation: no larger than without a limit at all
    assert np.max(np.abs(bounded)) < 1.01 * np.max(np.abs(free))
