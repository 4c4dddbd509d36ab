"""The courseware's full-state feedback against answers computed another way."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import expm

from flexjoint_ros.core.command import Command
from flexjoint_ros.core.controller import Gains
from flexjoint_ros.core.filters import FilteredDerivative
from flexjoint_ros.core.model import (
    UNIT_DC_REFERENCE,
    QuanserParams,
    phase_model,
    physical_state_space,
    reference_preset,
)
from flexjoint_ros.core.plant import Disturbance
from flexjoint_ros.core.sampled import SampledScenario, simulate_sampled
from flexjoint_ros.core.statefeedback import COURSEWARE_POLES, StateFeedbackController, lqr_gain, place_gain
from flexjoint_ros.errors import ParameterError

P = QuanserParams()
A, B = physical_state_space(P)


def ackermann(A: np.ndarray, B: np.ndarray, poles) -> np.ndarray:
    """K = [0 0 0 1] C^-1 phi(A), C the controllability matrix, phi the desired polynomial."""
    C = np.column_stack([np.linalg.matrix_power(A, i) @ B for i in range(4)])
    coeffs = np.real(np.poly(poles))  # s^4 + c1 s^3 + ... + c4
    phi = sum(c * np.linalg.matrix_power(A, 4 - i) for i, c in enumerate(coeffs))
    return np.linalg.solve(C.T, np.eye(4)[3]) @ phi


def test_the_courseware_gain_is_ackermanns_and_places_the_requested_poles():
    K = place_gain(A, B, COURSEWARE_POLES)
    np.testing.assert_allclose(K, ackermann(A, B, COURSEWARE_POLES), rtol=1e-9)
    placed = np.sort_complex(np.linalg.eigvals(A - np.outer(B, K)))
    np.testing.assert_allclose(placed, np.sort_complex(np.array(COURSEWARE_POLES)), atol=1e-9)
    # the dominant pair is wn = 20 rad/s, zeta = 0.6
    dominant = placed[np.argmax(placed.real)]
    assert abs(dominant) == pytest.approx(20.0, rel=1e-12) and -dominant.real / abs(dominant) == pytest.approx(0.6)


def test_the_lqr_gain_puts_the_loop_on_the_stable_eigenvalues_of_the_hamiltonian():
    Q, R = np.diag([200.0, 300.0, 1.0, 1.0]), 1.0
    K = lqr_gain(A, B, np.diag(Q), R)
    H = np.block([[A, -np.outer(B, B) / R], [-Q, -A.T]])
    stable = np.sort_complex([v for v in np.linalg.eigvals(H) if v.real < 0])
    np.testing.assert_allclose(np.sort_complex(np.linalg.eigvals(A - np.outer(B, K))), stable, rtol=1e-7)


@pytest.mark.parametrize(
    ("poles", "match"),
    [
        ((-1.0, -2.0, -3.0), "need 4 finite values"),
        ((-1.0, -2.0, -3.0, 0.5), "left half-plane"),
        ((complex(-1, 1), -2.0, -3.0, -4.0), "conjugate pairs"),
        ((-2.0, -2.0, -3.0, -4.0), "distinct"),
    ],
)
def test_poles_that_cannot_be_placed_are_refused_with_the_reason(poles, match):
    with pytest.raises(ParameterError, match=match):
        place_gain(A, B, poles)


def test_lqr_weights_that_are_not_a_cost_are_refused():
    with pytest.raises(ParameterError, match="positive semi-definite"):
        lqr_gain(A, B, [1.0, -1.0, 0.0, 0.0], 1.0)
    with pytest.raises(ParameterError, match="R"):
        lqr_gain(A, B, [1.0, 1.0, 0.0, 0.0], 0.0)


def test_the_sampled_loop_with_state_feedback_equals_the_exact_discrete_lti_solution():
    # No limit, no quantisation, no disturbance: plant (ZOH, exact), Tustin velocity filter and
    # u = K (x_d - s) make one linear system of 8 states (plant 4, filter 2 x 2), built here
    # from the matrices alone and advanced by its own matrix.
    ts, r, n = 1e-3, 0.3, 3000
    sc = SampledScenario(
        phase_model(P), UNIT_DC_REFERENCE, Gains(5.0, 0.01, ts), duration=n * ts, true_params=P, uncertainty=0.0,
        disturbance=Disturbance(0.0), voltage_limit=None, counts_per_rev=None, command=Command("step", r),
        law="state_feedback",
    )  # fmt: skip
    run = simulate_sampled(sc, record=True)
    K = StateFeedbackController(P, sample_time=ts).K
    E = expm(np.block([[A, B[:, None]], [np.zeros((1, 5))]]) * ts)
    Phi, Gam = E[:4, :4], E[:4, 4]
    f = FilteredDerivative(sc.cutoffs_hz, sample_time=ts, damping=sc.filter_damping)
    b, a = f.coefficients
    # state X = [x (4), w_theta (2), w_alpha (2)]; the measurement at sample i is read before the step
    M = np.zeros((8, 8))  # X' = M X + N r
    N = np.zeros(8)
    # velocities v_c = b0 p_c + w_c0 (p_c = x_c): s = S X
    S = np.zeros((4, 8))
    S[0, 0] = S[1, 1] = 1.0
    for c in range(2):
        S[2 + c, c], S[2 + c, 4 + 2 * c] = b[c, 0], 1.0
    u_row, u_r = -K @ S, K[0]  # u = u_row X + u_r r
    M[:4] = Phi @ np.eye(4, 8) + np.outer(Gam, u_row)
    N[:4] = Gam * u_r
    for c in range(2):
        v = S[2 + c]  # the filter's output this sample
        w0, w1 = 4 + 2 * c, 5 + 2 * c
        M[w0] = b[c, 1] * np.eye(8)[c] - a[c, 1] * v + np.eye(8)[w1]
        M[w1] = b[c, 2] * np.eye(8)[c] - a[c, 2] * v
    X = np.zeros(8)  # at rest at 0: the filter reset at 0 is w = 0
    tips = []
    for _ in range(n):
        tips.append(X[0] + X[1])
        X = M @ X + N * r
    np.testing.assert_allclose(run.trajectories["y"], tips, rtol=0, atol=1e-9)
    assert abs(tips[-1] - r) < 1e-3  # and it reaches the set-point: the plant's integrator, no feed-forward


def test_state_feedback_is_for_the_physical_plant_and_has_no_gains_to_change():
    with pytest.raises(ParameterError, match="physical model"):
        SampledScenario(phase_model(P), UNIT_DC_REFERENCE, Gains(5.0, 0.01, 1e-3), law="state_feedback")
    with pytest.raises(ParameterError, match="not one of"):
        SampledScenario(phase_model(P), UNIT_DC_REFERENCE, Gains(5.0, 0.01, 1e-3), true_params=P, law="pid")


def test_a_batch_of_state_feedback_runs_equals_the_single_runs():
    common = {
        "nominal": phase_model(P), "reference": UNIT_DC_REFERENCE, "duration": 1.0, "true_params": P,
        "command": Command("square", 0.35, 0.5), "law": "state_feedback",
    }  # fmt: skip
    unc = [0.0, 0.4]
    batch = simulate_sampled(
        SampledScenario(gains=[Gains(5.0, 0.01, 1e-3)] * 2, uncertainty=unc, **common), record=True
    )
    for i, u in enumerate(unc):
        one = simulate_sampled(SampledScenario(gains=Gains(5.0, 0.01, 1e-3), uncertainty=u, **common), record=True)
        np.testing.assert_allclose(batch.trajectories["u"][:, i], one.trajectories["u"], rtol=0, atol=1e-9)
        assert float(one.time_at_limit) > 0  # the courseware gain saturates at a 0.7 rad edge


def test_the_courseware_form_of_the_poles_is_the_courseware_poles_and_the_defaults_design_them():
    from flexjoint_ros.core.statefeedback import design_poles
    from flexjoint_ros.parameters import ControllerConfig

    np.testing.assert_allclose(design_poles([20.0, 0.6, 30.0, 40.0]), COURSEWARE_POLES, atol=1e-12)
    cfg = ControllerConfig.from_params({"law": "state_feedback"})
    np.testing.assert_allclose(cfg.feedback_gain, place_gain(A, B, COURSEWARE_POLES), rtol=1e-12)
    lqr = ControllerConfig.from_params({"feedback_design": "lqr", "lqr_q": [100.0, 0.0, 0.0, 0.0], "lqr_r": 2.0})
    np.testing.assert_allclose(lqr.feedback_gain, lqr_gain(A, B, [100.0, 0.0, 0.0, 0.0], 2.0), rtol=1e-12)


@pytest.mark.parametrize(
    ("values", "match"),
    [
        ({"feedback_poles": [20.0, 1.2, 30.0, 40.0]}, r"feedback_poles: zeta=1.2 must be in \(0, 1\)"),
        ({"feedback_poles": [20.0, 0.6, 30.0]}, r"feedback_poles: need \[wn, zeta, p3, p4\]"),
        ({"feedback_poles": [20.0, 0.6, 30.0, 30.0]}, r"feedback_poles: poles: .* distinct"),
        ({"feedback_design": "lqr", "lqr_q": [1.0, -1.0, 0.0, 0.0]}, r"lqr_q, lqr_r: Q: must be positive"),
        ({"feedback_design": "pid"}, r"feedback_design"),
    ],
)
def test_a_state_feedback_design_that_cannot_be_made_is_refused_naming_the_parameter(values, match):
    from flexjoint_ros.parameters import ControllerConfig

    with pytest.raises(ParameterError, match=match):
        ControllerConfig.from_params(values)


def test_integral_action_places_the_augmented_loops_five_poles_and_removes_a_constant_disturbance():
    from flexjoint_ros.core.statefeedback import place_integral_gain

    K, Ki = place_integral_gain(A, B, COURSEWARE_POLES, 15.0)
    # the augmented loop written out: [s; xi]' = [[A - B K, B Ki], [-C, 0]] [s; xi] + [0; r]
    Acl = np.zeros((5, 5))
    Acl[:4, :4] = A - np.outer(B, K)
    Acl[:4, 4] = B * Ki
    Acl[4, :2] = -1.0
    want = np.sort_complex(np.array([*COURSEWARE_POLES, -15.0]))
    np.testing.assert_allclose(np.sort_complex(np.linalg.eigvals(Acl)), want, atol=1e-6)
    # a (nearly) constant input disturbance: with the integral the tip settles at the set-point, without it it does not
    p = QuanserParams()
    # 1.5 sin(2 pi t / 24): at its peak, nearly constant, at the end of the 6 s
    base = {"duration": 6.0, "true_params": p, "disturbance": Disturbance(1.5, 1 / 24), "command": Command("step", 0.2)}
    nominal, ref, gains = phase_model(p), reference_preset("unit_dc"), Gains(5.0, 0.01, 1e-3)
    with_i = simulate_sampled(
        SampledScenario(nominal, ref, gains, law="state_feedback_i", integral_feedback=(tuple(K), Ki), **base),
        record=True,
    ).trajectories
    plain = simulate_sampled(
        SampledScenario(nominal, ref, gains, law="state_feedback", **base), record=True
    ).trajectories
    assert abs(with_i["y"][-1] - 0.2) < 2e-3 and abs(plain["y"][-1] - 0.2) > 0.02


@pytest.mark.slow
@pytest.mark.parametrize("law", ["smc_bl", "state_feedback_i"])
def test_the_baselines_batched_equal_their_one_loop_runs(law):
    from flexjoint_ros.core.statefeedback import place_integral_gain

    p = QuanserParams()
    K, Ki = place_integral_gain(A, B, COURSEWARE_POLES)
    kw = {
        "duration": 2.0, "true_params": p, "disturbance": Disturbance(2.0, 1 / (2 * np.pi)),
        "command": Command("square", 0.35, 1.0), "law": law, "integral_feedback": (tuple(K), Ki),
    }  # fmt: skip
    nominal, ref = phase_model(p), reference_preset("courseware")
    batch = simulate_sampled(
        SampledScenario(nominal, ref, Gains(5.0, 0.01, 1e-3), uncertainty=[0.0, 0.4], **kw), record=True
    )
    for i, unc in enumerate((0.0, 0.4)):
        one = simulate_sampled(
            SampledScenario(nominal, ref, Gains(5.0, 0.01, 1e-3), uncertainty=unc, **kw), record=True
        )
        np.testing.assert_allclose(batch.trajectories["u"][:, i], one.trajectories["u"], rtol=0, atol=1e-9)
