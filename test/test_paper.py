"""The paper's example against an exact solution written here from the brief.

The closed loop with a unit-step command and d = 2 sin t is linear and
time-invariant once sin t, cos t and u_m are added as states, so its solution
at the 1 ms samples is a power of one matrix exponential: no integrator.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.linalg import expm

from flexjoint_ros.app.paper import run_paper

pytestmark = pytest.mark.slow

A_NOM_ROW = np.array([0.0, -10007.0, -837.0, -28.0])
B4 = 10007.0
AM_ROW = np.array([0.0, -560.0, -320.0, -85.0])
BM4 = 160.0
CASES = [(1.0, 0.01), (5.0, 0.01), (1.0, 0.001), (5.0, 0.001)]


def exact_paper_case(k: float, tau: float, *, use_ude: bool = True) -> dict[str, float]:
    """Closed loop, x = [z(4), z_m(4), zeta, int sigma, sin t, cos t, u_m]."""
    L = (A_NOM_ROW - AM_ROW) / B4
    M = BM4 / B4
    btb = B4**2
    n = 13
    # sigma = B4 z4 + zeta as a row over x
    s = np.zeros(n)
    s[3], s[8] = B4, 1.0
    # u = -L z + M u_m - k sigma/btb - (sigma + k I)/(tau btb)
    u = np.zeros(n)
    u[:4] = -L
    u[12] = M
    u -= k / btb * s
    if use_ude:
        u -= (s + k * np.eye(n)[9]) / (tau * btb)
    F = np.zeros((n, n))
    F[0:3, 1:4] = np.eye(3)
    F[3, :4] = 1.4 * A_NOM_ROW  # true plant: last row x 1.4
    F[3] += 1.4 * B4 * u  # true b4 x 1.4
    F[3, 10] += B4 * 2.0  # d = 2 sin t through the nominal b
    F[4:7, 5:8] = np.eye(3)
    F[7, 4:8] = AM_ROW
    F[7, 12] = BM4
    F[8, :4] = -B4 * AM_ROW
    F[8, 12] = -B4 * BM4
    F[9] = s
    F[10, 11], F[11, 10] = 1.0, -1.0
    Phi = expm(F * 1e-3)
    x = np.zeros(n)
    x[11], x[12] = 1.0, 1.0  # cos 0 = 1, unit step
    X = np.empty((10001, n))
    for i in range(10001):
        X[i] = x
        x = Phi @ x
    e = X[:, 0] - X[:, 4]
    return {
        "rms_tracking_error": float(np.sqrt(np.mean(e**2))),
        "max_abs_tracking_error": float(np.max(np.abs(e))),
        "max_abs_sigma": float(np.max(np.abs(X @ s))),
        "max_abs_voltage": float(np.max(np.abs(X @ u))),
    }


@pytest.fixture(scope="module")
def paper_report(tmp_path_factory):
    out = tmp_path_factory.mktemp("paper")
    run_paper(out, plots=False)
    return json.loads((out / "paper.json").read_text())


def test_paper_json_has_the_documented_layout(paper_report):
    assert set(paper_report) == {"assumptions", "cases", "without_ude"}
    metrics = {"rms_tracking_error", "max_abs_tracking_error", "max_abs_sigma", "max_abs_voltage"}
    assert [(r["k"], r["tau"]) for r in paper_report["cases"]] == CASES
    assert all(set(r) == {"k", "tau", *metrics} for r in paper_report["cases"])
    # without the UDE tau plays no part: one row per k, not one per tau
    assert [r["k"] for r in paper_report["without_ude"]] == [1.0, 5.0]
    assert all(set(r) == {"k", *metrics} for r in paper_report["without_ude"])
    assert "unit step" in paper_report["assumptions"]["command"]


def test_the_assumptions_do_not_claim_a_voltage_bound_the_table_breaks(paper_report):
    worst = max(r["max_abs_voltage"] for r in paper_report["without_ude"])
    assert worst > 10.0  # the without-UDE law asks for more than the amplifier has
    assert "below 2 V" not in json.dumps(paper_report["assumptions"])
    assert "10 V" in paper_report["assumptions"]["saturation"]


@pytest.mark.parametrize("i", range(4))
def test_paper_case_matches_the_exact_solution(paper_report, i):
    row = paper_report["cases"][i]
    ref = exact_paper_case(row["k"], row["tau"])
    for key in ("rms_tracking_error", "max_abs_tracking_error", "max_abs_sigma", "max_abs_voltage"):
        assert row[key] == pytest.approx(ref[key], rel=1e-9), key


def test_without_ude_matches_the_exact_solution(paper_report):
    for row in paper_report["without_ude"]:
        ref = exact_paper_case(row["k"], 0.01, use_ude=False)
        for key in ("rms_tracking_error", "max_abs_voltage"):
            assert row[key] == pytest.approx(ref[key], rel=1e-9), key


@pytest.mark.parametrize(("k", "tau", "use_ude"), [(5.0, 0.01, True), (1.0, 0.001, True), (5.0, 0.01, False)])
def test_the_exact_loop_agrees_with_the_dop853_integration(k, tau, use_ude):
    from flexjoint_ros.app.paper import paper_loop
    from flexjoint_ros.core.continuous import simulate_continuous, simulate_exact

    loop = paper_loop(k, tau, use_ude=use_ude)
    exact = simulate_exact(loop, duration=10.0).metrics()
    integrated = simulate_continuous(loop, duration=10.0).metrics()
    for key in ("rms_tracking_error", "max_abs_voltage"):
        assert exact[key] == pytest.approx(integrated[key], rel=1e-6), key


def test_the_exact_loop_refuses_what_is_not_linear_or_not_a_step():
    from dataclasses import replace

    from flexjoint_ros.app.paper import paper_loop
    from flexjoint_ros.core.command import Command
    from flexjoint_ros.core.continuous import simulate_exact
    from flexjoint_ros.errors import SimulationError

    with pytest.raises(SimulationError, match="voltage limit makes the loop nonlinear"):
        simulate_exact(replace(paper_loop(5.0, 0.01), voltage_limit=10.0), duration=1.0)
    with pytest.raises(SimulationError, match=r"takes a step command .* got 'square'"):
        simulate_exact(paper_loop(5.0, 0.01), duration=1.0, command=Command("square"))


def test_error_falls_as_k_rises_and_tau_falls_as_section_vi_states(paper_report):
    rms = {(r["k"], r["tau"]): r["rms_tracking_error"] for r in paper_report["cases"]}
    assert rms[(5.0, 0.01)] < rms[(1.0, 0.01)]
    assert rms[(5.0, 0.001)] < rms[(1.0, 0.001)]
    assert rms[(1.0, 0.001)] < rms[(1.0, 0.01)]
    assert rms[(5.0, 0.001)] < rms[(5.0, 0.01)]


def test_the_estimator_buys_an_order_of_magnitude_or_more(paper_report):
    without = {r["k"]: r["rms_tracking_error"] for r in paper_report["without_ude"]}
    for with_ in paper_report["cases"]:
        assert without[with_["k"]] > 10 * with_["rms_tracking_error"]


def test_brief_reference_figures_are_reproduced(paper_report):
    # Brief section 2: 0.110, 0.032, 0.011, 0.0032 rad; max |u| 1.7-1.8 V.
    rms = [r["rms_tracking_error"] for r in paper_report["cases"]]
    np.testing.assert_allclose(rms, [0.110, 0.032, 0.011, 0.0032], rtol=0.02)
    assert all(1.7 <= r["max_abs_voltage"] <= 1.8 for r in paper_report["cases"])
