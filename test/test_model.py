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
