from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import expm

from flexjoint_ros.core.model import (
    PAPER_PLANT,
    PAPER_REFERENCE,
    UNIT_DC_REFERENCE,
    QuanserParams,
    from_phase,
    phase_model,
    phase_transform,
    physical_state_space,
    reference_preset,
    to_phase,
)
from flexjoint_ros.errors import ParameterError

PAPER_A_ROW = np.array([0.0, -10007.0, -837.0, -28.0])


def test_derived_phase_matrix_matches_the_papers_within_0_1_percent():
    A = phase_model(QuanserParams()).A
    A_paper = PAPER_PLANT.A
    # As a matrix (Frobenius norm): 0.04 %. Entry by entry a44 is the furthest
    # off (-28.24 against the printed -28, 0.8 %: Beq is not given in the paper).
    assert np.linalg.norm(A - A_paper) / np.linalg.norm(A_paper) < 1e-3
    rel = np.abs(A[3, 1:] / A_paper[3, 1:] - 1.0)
    np.testing.assert_array_less(rel, [1e-3, 2e-3, 1e-2])
    assert A[3, 0] == 0.0


def test_derived_b4_is_the_physical_value_not_the_papers_erratum():
    # Ks F2 / Jarm, computed here from the brief's formula.
    p = QuanserParams()
    f2 = p.eta_m * p.eta_g * p.Kt * p.Kg / (p.Jeq * p.Rm)
    assert phase_model(p).b4 == pytest.approx(p.Ks * f2 / p.Jarm, rel=1e-12)
    assert phase_model(p).b4 == pytest.approx(17622, rel=1e-3)  # the brief's figure (section 3)


def test_transformation_maps_physical_dynamics_onto_the_companion_form():
    p = QuanserParams()
    A, B = physical_state_space(p)
    T = phase_transform(p)
    pm = phase_model(p)
    np.testing.assert_allclose(T @ A @ np.linalg.inv(T), pm.A, atol=1e-8 * np.abs(pm.A).max())
    np.testing.assert_allclose(T @ B, pm.B, rtol=1e-12)


def test_physical_and_phase_simulations_from_the_same_state_agree_to_1e_9():
    p = QuanserParams()
    A, B = physical_state_space(p)
    pm = phase_model(p)
    s0 = np.array([0.1, -0.02, 0.3, 0.5])
    z0 = to_phase(s0, p)
    for t, v in [(0.05, 1.0), (0.5, -2.0), (2.0, 0.3)]:
        # Held voltage v over [0, t]: exact solution from one augmented exponential each.
        def held(A_, B_, x0, t=t, v=v):
            M = np.zeros((5, 5))
            M[:4, :4], M[:4, 4] = A_, B_
            return (expm(M * t) @ np.append(x0, v))[:4]

        s_t = held(A, B, s0)
        z_t = held(pm.A, pm.B, z0)
        np.testing.assert_allclose(to_phase(s_t, p), z_t, rtol=1e-9, atol=1e-9 * np.abs(z_t).max())
        np.testing.assert_allclose(from_phase(z_t, p), s_t, rtol=1e-9, atol=1e-9)


def test_phase_round_trip_on_a_batch():
    p = QuanserParams()
    s = np.random.default_rng(1).normal(size=(7, 4))
    np.testing.assert_allclose(from_phase(to_phase(s, p), p), s, atol=1e-12)


def test_wrong_state_shape_is_refused():
    with pytest.raises(ParameterError, match=r"shape \(4,\) or \(N, 4\)"):
        to_phase(np.zeros(3), QuanserParams())


def test_negative_stiffness_is_refused_by_name():
    with pytest.raises(ParameterError, match=r"Ks must be > 0, got -1.0"):
        QuanserParams(Ks=-1.0)


def test_efficiency_above_one_is_refused():
    with pytest.raises(ParameterError, match="eta_m is an efficiency"):
        QuanserParams(eta_m=1.2)


def test_scaling_an_unknown_parameter_is_refused():
    with pytest.raises(ParameterError, match=r"unknown Quanser parameter\(s\) \['Kx'\]"):
        QuanserParams().scaled(Kx=2.0)


def test_paper_perturbation_scales_last_row_and_b4():
    pert = PAPER_PLANT.perturbed(0.4)
    np.testing.assert_allclose(pert.a, 1.4 * PAPER_A_ROW)
    assert pert.b4 == pytest.approx(1.4 * 10007)


def test_paper_reference_integrates_and_unit_dc_reference_has_unit_gain():
    assert PAPER_REFERENCE.dc_gain == float("inf")
    assert UNIT_DC_REFERENCE.dc_gain == pytest.approx(1.0)
    # The unit-DC poles: the paper's three non-zero poles and -2.
    paper_poles = np.linalg.eigvals(PAPER_REFERENCE.A)
    expected = np.sort_complex(np.append(paper_poles[np.abs(paper_poles) > 1e-9], -2.0))
    np.testing.assert_allclose(np.sort_complex(np.linalg.eigvals(UNIT_DC_REFERENCE.A)), expected, atol=1e-8)
    # Steady state of a unit step is 1 rad of tip angle.
    Am, Bm = UNIT_DC_REFERENCE.A, UNIT_DC_REFERENCE.B
    assert -(np.linalg.solve(Am, Bm))[0] == pytest.approx(1.0)


def test_unknown_reference_preset_is_refused_with_the_choices():
    with pytest.raises(ParameterError, match=r"unknown reference model 'fast'.*\['courseware', 'paper', 'unit_dc'\]"):
        reference_preset("fast")


# --------------------------------------------------------------------------- the reference by its poles


def test_a_reference_by_its_poles_has_those_poles_and_unit_dc_gain():
    from flexjoint_ros.core.model import COURSEWARE_REFERENCE, unit_dc_reference

    for spec in ([20.0, 0.6, 30.0, 40.0], [5.0, 1.0, 8.0, 12.0], [12.0, 0.3, 50.0, 60.0]):
        wn, zeta, p3, p4 = spec
        ref = unit_dc_reference(spec)
        # the poles written out here: the pair -zeta wn +/- j wn sqrt(1 - zeta^2), -p3, -p4
        pair = -zeta * wn + 1j * wn * np.sqrt(1 - zeta**2)
        want = np.sort_complex(np.array([pair, np.conj(pair), -p3, -p4]))
        np.testing.assert_allclose(np.sort_complex(np.linalg.eigvals(ref.A)), want, atol=1e-6 * wn)
        # unit DC: the model's tip at rest under a constant u_m is u_m (-A^-1 B, first entry)
        assert -np.linalg.solve(ref.A, ref.B)[0] == pytest.approx(1.0, rel=1e-12)
    # the courseware preset: the state feedback's default poles, -12 +/- 16j, -30, -40
    np.testing.assert_allclose(
        np.sort_complex(np.linalg.eigvals(COURSEWARE_REFERENCE.A)),
        np.sort_complex(np.array([-12 + 16j, -12 - 16j, -30, -40])),
        atol=1e-9,
    )
    assert reference_preset("courseware") is COURSEWARE_REFERENCE


@pytest.mark.parametrize(
    ("poles", "match"),
    [
        (
            [20.0, 0.6, -30.0, 40.0],
            r"reference_poles: p3 must be > 0 rad/s, got -30.0: the pole at 30 rad/s would not be in the left half",
        ),
        (
            [-20.0, 0.6, 30.0, 40.0],
            r"reference_poles: wn must be > 0 rad/s, got -20.0: .* would not be in the left half-plane \(unstable\)",
        ),
        ([20.0, 1.2, 30.0, 40.0], r"reference_poles: zeta=1.2 must be in \(0, 1\]"),
        ([20.0, 0.0, 30.0, 40.0], r"reference_poles: zeta=0.0 must be in \(0, 1\]"),
        ([20.0, 0.6, 30.0], r"reference_poles: need \[wn, zeta, p3, p4\]"),
        ([20.0, 0.6, 30.0, 300.0], r"fastest pole, 300 rad/s, is too fast for the sample time Ts=0.001 s"),
        ([40.0, 0.6, 60.0, 80.0], r"faster than the loop can follow at Ts=0.001 s: on a 0.02 rad step the law asks"),
    ],
)
def test_a_reference_pole_set_that_cannot_be_followed_is_refused_with_its_reason(poles, match):
    from flexjoint_ros.parameters import ControllerConfig

    with pytest.raises(ParameterError, match=match):
        ControllerConfig.from_params({"reference_model": "poles", "reference_poles": poles})
    # checked whatever the model is: a later switch to 'poles' cannot fail on them
    with pytest.raises(ParameterError, match=match):
        ControllerConfig.from_params({"reference_model": "unit_dc", "reference_poles": poles})


def test_the_followable_bound_sits_between_the_state_feedbacks_poles_and_twice_them():
    # the loop asks less than the amplifier's 10 V on a 0.02 rad step with the courseware poles
    # scaled 1.75 x, and 10 V or more at 2 x (core/sampled.py check_followable)
    from flexjoint_ros.core.controller import Gains
    from flexjoint_ros.core.model import unit_dc_reference
    from flexjoint_ros.core.sampled import check_followable

    gains = Gains(5.0, 0.01, 1e-3)
    assert check_followable(unit_dc_reference([35.0, 0.6, 52.5, 70.0]), gains) < 10.0
    with pytest.raises(ParameterError, match="faster than the loop can follow"):
        check_followable(unit_dc_reference([40.0, 0.6, 60.0, 80.0]), gains)


# --------------------------------------------------------------------------- the link's own damping


def _damped_ode(p: QuanserParams, volts: float):
    """The rig with a damped link, written out from the torques (not the package's matrices):
    Jeq theta'' = Ks alpha + Barm alpha' - Beq_total theta' + motor; Jarm (theta'' + alpha'') =
    -Ks alpha - Barm alpha'."""
    f1 = (p.eta_m * p.eta_g * p.Kt * p.Km * p.Kg**2 + p.Beq * p.Rm) / (p.Jeq * p.Rm)
    f2 = p.eta_m * p.eta_g * p.Kt * p.Kg / (p.Jeq * p.Rm)

    def f(_t, s):
        theta_dot, alpha, alpha_dot = s[2], s[1], s[3]
        spring = p.Ks * alpha + p.Barm * alpha_dot
        theta_dd = spring / p.Jeq - f1 * theta_dot + f2 * volts
        tip_dd = -spring / p.Jarm
        return [theta_dot, alpha_dot, theta_dd, tip_dd - theta_dd]

    return f


def test_the_exact_step_with_the_links_damping_agrees_with_solve_ivp():
    from scipy.integrate import solve_ivp

    from flexjoint_ros.core.model import physical_matrices
    from flexjoint_ros.core.plant import PlantSimulator

    p = QuanserParams(Barm=0.02)
    A, B = physical_matrices(p, 0.0)
    sim = PlantSimulator(A, B, sample_time=1e-3, x0=(0.0, 0.05, 0.0, 0.0))
    for _ in range(300):
        sim.step(1.5)
    sol = solve_ivp(_damped_ode(p, 1.5), (0.0, 0.3), [0.0, 0.05, 0.0, 0.0], method="DOP853", rtol=1e-11, atol=1e-13)
    np.testing.assert_allclose(sim.x, sol.y[:, -1], rtol=0, atol=1e-8)
    # and T still maps it exactly: T A T^-1 is phase_matrices' A (the damping's two entries included)
    from flexjoint_ros.core.model import phase_matrices

    As, Bs = physical_state_space(p)
    Az, Bz = phase_matrices(p)
    T = phase_transform(p)
    np.testing.assert_allclose(T @ As @ np.linalg.inv(T), Az, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(T @ Bs, Bz, rtol=1e-12)
    assert Az[1, 3] == pytest.approx(p.Barm / p.Ks, rel=1e-12)


@pytest.mark.slow
def test_with_the_servo_held_the_link_rings_at_sqrt_ks_over_jarm_and_decays_with_its_damping_ratio():
    from flexjoint_ros.core.model import physical_matrices
    from flexjoint_ros.core.plant import PlantSimulator

    # a servo that cannot move: an immense Jeq (F1 and the reaction on theta vanish with it)
    p = QuanserParams(Barm=0.004, Jeq=1e9)
    A, B = physical_matrices(p, 0.0)
    ts = 1e-4
    sim = PlantSimulator(A, B, sample_time=ts, x0=(0.0, 0.1, 0.0, 0.0))
    alpha = []
    for _ in range(20000):
        alpha.append(sim.x[1])
        sim.step(0.0)
    alpha = np.array(alpha)
    peaks = [i for i in range(1, len(alpha) - 1) if alpha[i - 1] < alpha[i] >= alpha[i + 1] and alpha[i] > 0]
    period = np.mean(np.diff(peaks)) * ts
    wn, zeta = np.sqrt(p.Ks / p.Jarm), p.Barm / (2 * np.sqrt(p.Ks * p.Jarm))
    wd = wn * np.sqrt(1 - zeta**2)
    assert 2 * np.pi / period == pytest.approx(wd, rel=2e-3)
    # the logarithmic decrement between successive peaks: 2 pi zeta / sqrt(1 - zeta^2)
    delta = np.mean(np.log(alpha[peaks[:-1]] / alpha[peaks[1:]]))
    assert delta / np.sqrt(4 * np.pi**2 + delta**2) == pytest.approx(zeta, rel=1e-2)
    assert zeta == pytest.approx(0.0303, rel=1e-2)  # 0.004 N m s/rad on the paper's arm


def test_a_negative_link_damping_is_refused():
    with pytest.raises(ParameterError, match=r"Barm \(the link's damping\) must be finite and >= 0"):
        QuanserParams(Barm=-0.01)


def test_the_unit_dc_reference_settles_to_2_percent_in_2_29_s_and_5_percent_in_2_03_s_without_overshoot():
    """The figures docs/explanation/law.md gives for the shipped model, from its step response by
    scipy's lsim (the model's polynomial written out here, not read from the package)."""
    import scipy.signal as sg

    t = np.arange(0.0, 10.0, 1e-4)
    _, y, _ = sg.lsim(sg.TransferFunction([1120.0], [1.0, 87.0, 490.0, 1200.0, 1120.0]), np.ones_like(t), t)
    assert np.max(y) < 1.0 + 1e-5
    settled = {band: t[np.nonzero(np.abs(y - 1.0) > band)[0][-1] + 1] for band in (0.05, 0.02)}
    assert settled[0.02] == pytest.approx(2.29, abs=0.005)
    assert settled[0.05] == pytest.approx(2.03, abs=0.01)
    # and the package's model is that polynomial
    assert tuple(UNIT_DC_REFERENCE.A[3]) == (-1120.0, -1200.0, -490.0, -87.0)
    assert UNIT_DC_REFERENCE.B[3] == 1120.0
