from __future__ import annotations

import math

import numpy as np
import pytest

from flexjoint_ros.core.continuous import ContinuousLoop, closed_loop_dynamics
from flexjoint_ros.core.controller import Gains, UdeSlidingModeController
from flexjoint_ros.core.model import PAPER_PLANT, PAPER_REFERENCE
from flexjoint_ros.core.plant import Disturbance
from flexjoint_ros.errors import ParameterError, StabilityError

TS = 1e-3


def test_sigma_starts_at_zero_from_any_initial_state():
    c = UdeSlidingModeController(PAPER_PLANT, PAPER_REFERENCE, Gains(5, 0.01, TS))
    z0 = np.array([0.3, -1.0, 2.0, 40.0])
    c.reset(z0)
    assert c.step(z0, 1.0).sigma == pytest.approx(0.0, abs=1e-9)


@pytest.mark.parametrize(("k", "tau"), [(1.0, 0.01), (5.0, 0.001), (3.0, 0.05)])
def test_closed_loop_has_the_eq37_eigenvalues_minus_k_and_minus_one_over_tau(k, tau):
    # Eq. 37 holds for an uncertainty that does not depend on the state (here none:
    # a state-dependent e = D z + E u moves the poles). Linearise the continuous
    # loop numerically (it is linear: exact differences).
    loop = ContinuousLoop(PAPER_PLANT, PAPER_PLANT, PAPER_REFERENCE, k, tau, Disturbance(0.0, 0.0))
    J = np.column_stack([closed_loop_dynamics(0.0, e, 0.0, loop) for e in np.eye(10)])
    eig = np.linalg.eigvals(J)
    model = np.linalg.eigvals(PAPER_REFERENCE.A)
    # Expected: -k, -1/tau, and the model's poles twice (plant on the surface, and the model itself).
    expected = np.concatenate([[-k, -1.0 / tau], model, model])
    for lam in expected:
        dist = np.abs(eig - lam)
        i = int(np.argmin(dist))
        assert dist[i] < 1e-5 * max(1.0, abs(lam)), (lam, eig)
        eig = np.delete(eig, i)
    assert eig.size == 0


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"k": 0.0, "tau": 0.01}, r"k must be > 0 1/s, got 0.0"),
        ({"k": -1.0, "tau": 0.01}, r"k must be > 0 1/s, got -1.0"),
        ({"k": 1.0, "tau": 0.0}, r"tau must be > 0 s, got 0.0"),
        ({"k": 1.0, "tau": -0.01}, r"tau must be > 0 s, got -0.01"),
        ({"k": math.nan, "tau": 0.01}, r"k must be finite, got nan"),
        ({"k": 1.0, "tau": math.inf}, r"tau must be finite, got inf"),
        ({"k": "5", "tau": 0.01}, r"k must be a number, got '5'"),
        ({"k": True, "tau": 0.01}, r"k must be a number, got True"),
    ],
)
def test_invalid_gains_are_refused_with_the_value(kwargs, match):
    with pytest.raises(ParameterError, match=match):
        Gains(**kwargs)


def test_tau_below_sample_time_is_refused():
    with pytest.raises(StabilityError, match=r"tau=0.0005 s is below the sample time Ts=0.001 s"):
        Gains(1.0, 0.0005, TS)


def test_tau_equal_to_sample_time_is_accepted():
    assert Gains(1.0, TS, TS).tau == TS


def test_k_above_one_over_sample_time_is_refused():
    with pytest.raises(StabilityError, match=r"k=2000 1/s is above 1/Ts=1000 1/s"):
        Gains(2000.0, 0.01, TS)


def _run(
    c: UdeSlidingModeController,
    n: int,
    change_at: int | None = None,
    new: Gains | None = None,
    *,
    bumpless: bool = True,
):
    rng = np.random.default_rng(3)
    outs = []
    for i in range(n):
        if i == change_at:
            assert new is not None
            c.set_gains(new, bumpless=bumpless)
        z = rng.normal(size=4) * [0.1, 0.5, 2.0, 20.0]
        outs.append((z, c.zeta, c.integral, c.step(z, 1.0)))
    return outs


def test_a_plain_gain_change_moves_the_voltage_only_by_what_the_new_gains_imply():
    old, new = Gains(1.0, 0.01, TS), Gains(5.0, 0.002, TS)
    a = _run(UdeSlidingModeController(PAPER_PLANT, PAPER_REFERENCE, old), 50)
    b = _run(UdeSlidingModeController(PAPER_PLANT, PAPER_REFERENCE, old), 50, change_at=30, new=new, bumpless=False)
    # Before the change both controllers are the same.
    for (_, _, _, oa), (_, _, _, ob) in zip(a[:30], b[:30]):
        assert oa.u == ob.u
    # At the change the integrator states are kept ...
    _z, zeta, integral, out_b = b[30]
    _, zeta_a, integral_a, out_a = a[30]
    assert (zeta, integral) == (zeta_a, integral_a)
    # ... and the voltage moves by exactly the gain terms of the law (brief section 1).
    btb = PAPER_PLANT.b4**2
    sigma = out_a.sigma
    du = -(new.k - old.k) * sigma / btb - (1 / new.tau - 1 / old.tau) * sigma / btb
    du -= (new.k / new.tau - old.k / old.tau) * integral / btb
    assert out_b.u - out_a.u == pytest.approx(du, rel=1e-9, abs=1e-12)


def _gain_terms(g: Gains, sigma: float, integral: float) -> float:
    """The gain-dependent part of the law: -(k sigma + (sigma + k I)/tau) / b'b (brief section 1)."""
    return -(g.k * sigma + (sigma + g.k * integral) / g.tau) / PAPER_PLANT.b4**2


@pytest.mark.parametrize(
    ("old", "new"),
    [
        ((5.0, 0.01), (1000.0, 0.01)),
        ((1000.0, 0.01), (5.0, 0.01)),
        ((5.0, 0.01), (5.0, 0.001)),
        ((1.0, 0.001), (5.0, 0.1)),
    ],
)
def test_a_bumpless_gain_change_keeps_the_gain_terms_of_the_last_step(old, new):
    g0, g1 = Gains(*old, TS), Gains(*new, TS)
    c = UdeSlidingModeController(PAPER_PLANT, PAPER_REFERENCE, g0)
    outs = _run(c, 30)
    sigma = outs[-1][3].sigma
    before = _gain_terms(g0, sigma, c.integral)
    zeta = c.zeta
    c.set_gains(g1)
    assert _gain_terms(g1, sigma, c.integral) == pytest.approx(before, rel=1e-9, abs=1e-12)
    assert c.zeta == zeta  # the surface is not touched
    # A plain change would have stepped the voltage by the gain terms' difference.
    c2 = UdeSlidingModeController(PAPER_PLANT, PAPER_REFERENCE, g0)
    _run(c2, 30)
    c2.set_gains(g1, bumpless=False)
    assert abs(_gain_terms(g1, sigma, c2.integral) - before) > 1e-6


def test_sample_time_cannot_change_at_run_time():
    c = UdeSlidingModeController(PAPER_PLANT, PAPER_REFERENCE, Gains(1.0, 0.01, TS))
    with pytest.raises(ParameterError, match="sample_time cannot change at run time"):
        c.set_gains(Gains(1.0, 0.01, 2 * TS))


def test_continuous_gains_cannot_drive_a_discrete_controller():
    with pytest.raises(ParameterError, match="same sample_time"):
        UdeSlidingModeController(PAPER_PLANT, PAPER_REFERENCE, Gains(1.0, 0.01))


def test_batch_controller_equals_single_controllers():
    gains = [Gains(1.0, 0.01, TS), Gains(5.0, 0.001, TS), Gains(2.0, 0.004, TS)]
    batch = UdeSlidingModeController(PAPER_PLANT, PAPER_REFERENCE, gains, batch=3)
    singles = [UdeSlidingModeController(PAPER_PLANT, PAPER_REFERENCE, g) for g in gains]
    rng = np.random.default_rng(0)
    for _ in range(20):
        Z = rng.normal(size=(3, 4))
        ob = batch.step(Z, 0.7)
        for i, s in enumerate(singles):
            os_ = s.step(Z[i], 0.7)
            assert ob.u[i] == pytest.approx(os_.u, rel=1e-12, abs=1e-15)
            np.testing.assert_allclose(ob.z_m[i], os_.z_m, rtol=1e-12)


def test_a_reset_that_keeps_the_estimate_starts_from_the_last_disturbance_estimate():
    c = UdeSlidingModeController(PAPER_PLANT, PAPER_REFERENCE, Gains(5.0, 0.01, TS))
    outs = _run(c, 40)
    last = outs[-1][3].e_hat
    z = np.array([0.3, 0.1, -2.0, 15.0])
    c.reset(z, keep_estimate=True)
    first = c.step(z, 1.0)
    assert first.sigma == pytest.approx(0.0, abs=1e-9)
    assert first.e_hat == pytest.approx(last, rel=1e-12)
    c.reset(z)  # a plain reset forgets it
    assert c.step(z, 1.0).e_hat == pytest.approx(0.0, abs=1e-12)


@pytest.mark.slow
def test_a_recovery_starts_the_reported_model_at_the_joint_and_brings_the_joint_to_rest_at_the_set_point():
    # Nominal plant, full state, no disturbance: the law's only freedom is the recovery.
    # From a joint coasting at 3 rad/s with a ringing arm, the loop must follow the
    # recovery's prediction (e_dot = A_r e, integrated here by the plant's own exact step)
    # and end at rest at the set-point of the unit-DC model, which the reported model reaches.
    from flexjoint_ros.core.model import UNIT_DC_REFERENCE
    from flexjoint_ros.core.plant import NO_DISTURBANCE, PlantSimulator

    ts, r = 1e-4, -0.35
    c = UdeSlidingModeController(PAPER_PLANT, UNIT_DC_REFERENCE, Gains(5.0, 0.01, ts))
    plant = PlantSimulator(
        PAPER_PLANT.A, PAPER_PLANT.B, sample_time=ts, voltage_limit=None, disturbance=NO_DISTURBANCE,
        counts_per_rev=None, encoder_states=(0, 1, 2, 3), x0=[0.2, -3.0, -20.0, 600.0],
    )  # fmt: skip
    c.reset(plant.x, keep_estimate=True, recover=r)
    gaps, tips = [], []
    for _ in range(round(3.0 / ts)):
        out = c.step(plant.x, r)
        gaps.append(abs(plant.x[0] - out.z_m[0]))
        tips.append(plant.x[0])
        plant.step(out.u)
    assert gaps[0] < 1e-15  # the reported model starts at the joint
    assert max(gaps) < 1e-3  # and the joint follows it (first order in Ts)
    assert min(tips) >= r - 0.01  # no swing past the set-point
    assert abs(tips[-1] - r) < 1e-4 and abs(plant.x[1]) < 1e-3  # at rest there
    assert c.recovering == 0


def test_a_recovery_is_for_one_loop_and_outside_it_the_law_is_untouched():
    c = UdeSlidingModeController(PAPER_PLANT, PAPER_REFERENCE, Gains(5.0, 0.01, TS), batch=2)
    with pytest.raises(ParameterError, match="one loop"):
        c.reset(np.zeros((2, 4)), recover=1.0)
    a = UdeSlidingModeController(PAPER_PLANT, PAPER_REFERENCE, Gains(5.0, 0.01, TS))
    b = UdeSlidingModeController(PAPER_PLANT, PAPER_REFERENCE, Gains(5.0, 0.01, TS))
    b.reset(np.zeros(4), recover=1.0)
    b.reset(np.zeros(4))  # a plain reset ends a recovery
    z = np.array([0.1, 0.2, -3.0, 40.0])
    assert a.step(z, 1.0).u == b.step(z, 1.0).u
