"""One sampled run at the speed of plain floats: the single-run path of :func:`.simulate_sampled`.

The batch path advances N loops with numpy arrays; for one loop each numpy call
costs about a microsecond whatever its size, and a step makes about thirty of
them. Here the same step is written out in Python floats with every matrix
unpacked into locals, the disturbance and the command evaluated for the whole
run at once, and no allocation per step. The constants are the ones the
objects of the batch path computed, read through their public terms
(``PlantSimulator.transition``, ``FilteredDerivative.coefficients``,
``PhaseEstimator.T``, ``UdeSlidingModeController.terms``), and the law itself is
the controller's own two formulas (``ude_voltage``, ``integrator_rates``), called
with floats: one definition of the law, so the two paths give the same trajectory
up to rounding (tested to 1e-12). The calls cost about a fifth of the run.

A JIT compiler (numba) would run this loop faster, but it is not a dependency,
and its import and compilation would cost more than the 10 s run it speeds up.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from flexjoint_ros.core.controller import (
    UdeSlidingModeController,
    bumpless_integral,
    integrator_rates,
    switching_voltage,
    ude_voltage,
)
from flexjoint_ros.core.statefeedback import StateFeedbackController

if TYPE_CHECKING:
    from flexjoint_ros.core.filters import PhaseEstimator
    from flexjoint_ros.core.plant import PlantSimulator
    from flexjoint_ros.core.sampled import SampledScenario

FloatArray = NDArray[np.float64]

__all__ = ["run_scalar"]

#: 1.5 * 2**52: adding and subtracting it rounds a float to an integer, half to even.
_RINT = 6755399441055744.0


def reference_response(Ad: FloatArray, Bd: FloatArray, x0: FloatArray, u: FloatArray, *, block: int = 64) -> FloatArray:
    """``x[i]`` of ``x[i+1] = Ad x[i] + Bd u[i]`` from ``x[0] = x0``, for ``i < len(u)``.

    The reference model does not see the loop, so its whole trajectory is
    computed ahead: blocks of ``block`` samples at once (powers of ``Ad`` and the
    impulse response as a Toeplitz product), one small step between blocks.
    """
    n, m = len(u), block
    nb = -(-n // m)
    P = np.empty((m + 1, 4, 4))  # Ad^j
    P[0] = np.eye(4)
    for j in range(m):
        P[j + 1] = Ad @ P[j]
    h = P[:m] @ Bd  # h[j] = Ad^j Bd
    row, col = np.indices((m, m))
    toe = np.where((col < row)[..., None], h[np.clip(row - 1 - col, 0, m - 1)], 0.0)  # (m, m, 4)
    U = np.zeros(nb * m)
    U[:n] = u
    # Block b from its first state and its inputs: X_b = x_b P' + U_b toe', one block at
    # a time, the larger product by einsum: OpenBLAS threads a product of this size, and
    # its idle threads then spin on the other core for longer than the whole run.
    PT = np.ascontiguousarray(P[:m].transpose(2, 0, 1).reshape(4, m * 4))
    toeT = np.ascontiguousarray(toe.transpose(1, 0, 2).reshape(m, m * 4))
    X = np.empty((nb, m, 4))
    x = np.asarray(x0, dtype=np.float64)
    for b in range(nb):
        Ub = U[b * m : (b + 1) * m]
        X[b] = (x @ PT + np.einsum("l,lk->k", Ub, toeT)).reshape(m, 4)
        x = Ad @ X[b, m - 1] + Bd * Ub[m - 1]
    return X.reshape(nb * m, 4)[:n]


def _rows(M: FloatArray) -> list[float]:
    return [float(v) for v in np.asarray(M, dtype=np.float64).ravel()]


def run_scalar(
    sc: SampledScenario,
    plant: PlantSimulator,
    ctrl: UdeSlidingModeController | StateFeedbackController,
    est: PhaseEstimator | None,
    *,
    record: bool | str,
    tail: int,
) -> tuple[tuple[float, float, float, float, float, float, float], dict[str, list[Any]]]:
    """Run ``sc`` from the objects' present state; returns ``(sum e^2, max|e|, max|sigma|,
    max|v|, samples at the limit, steps, max|e| over the last tail samples)`` and the records."""
    Ts = plant.Ts
    steps = sc.steps
    # The plant: x' = Phi x + Gamma sat(v) + GammaW [sin wt, cos wt] (plant.step).
    Phi, Gamma, gw = plant.transition
    p00, p10, p20, p30, p01, p11, p21, p31, p02, p12, p22, p32, p03, p13, p23, p33 = _rows(Phi.T)
    g0, g1, g2, g3 = _rows(Gamma)
    wt = plant.disturbance.omega * (np.arange(steps) * Ts)
    dist = np.sin(wt)[:, None] * gw[:, 0] + np.cos(wt)[:, None] * gw[:, 1]  # (steps, 4)
    d0s, d1s, d2s, d3s = (dist[:, j].tolist() for j in range(4))
    vlim = plant.voltage_limit
    res = 0.0 if plant.counts_per_rev is None else 2.0 * math.pi / plant.counts_per_rev
    physical = est is not None
    if physical:
        assert est is not None
        fb, fa = est.derivative.coefficients
        b00, b01, b02, b10, b11, b12 = _rows(fb)
        # Tustin's biquad of wc^2 s / (...): b = g [1, 0, -1] per channel (filters.py), so
        # the b1 terms vanish and b2 = -b0: two products a channel fewer per step.
        assert b01 == b11 == 0.0 and b02 == -b00 and b12 == -b10
        a01, a02, a11, a12 = float(fa[0, 1]), float(fa[0, 2]), float(fa[1, 1]), float(fa[1, 2])
        w = est.derivative.state
        assert w is not None
        w00, w01, w10, w11 = _rows(w)
        # z = T s with s = [theta, alpha, theta_dot, alpha_dot]
        T = est.T
        tip1 = 1.0  # the tip angle: theta + alpha
    else:
        T = np.eye(4)  # the full state z is measured
        tip1 = 0.0  # the tip angle: z1
    # The law: the sliding-mode controller (UdeSlidingModeController.step: its terms and its two
    # formulas), or full-state feedback u = K (x_d - s) (StateFeedbackController.step).
    x0, x1, x2, x3 = _rows(plant.x)
    u_ms = sc.command.samples(steps, Ts)
    ums = u_ms.tolist()
    sf = isinstance(ctrl, StateFeedbackController)
    if isinstance(ctrl, StateFeedbackController):
        assert physical  # K is on s = [theta, alpha, theta_dot, alpha_dot], what the physical loop measures
        f0, f1, f2, f3 = _rows(ctrl.K)
        ki = 0.0 if ctrl.Ki is None else float(ctrl.Ki)  # integral action on the tip error (or none)
        xi = float(ctrl.xi)
        ff = 1.0 if ctrl.Ki is None else 0.0  # with integral action the servo form: no set-point feed-forward
        clim, use_ude = ctrl.voltage_limit, False
        z_m = np.multiply.outer(u_ms, ctrl.tip_to_z)  # x_d = [r, 0, 0, 0], in phase variables
        b4 = ibtb = M = bc3 = zu = k = it = zeta = integ = last_sigma = 0.0
        L0 = L1 = L2 = L3 = zz0 = zz1 = zz2 = zz3 = 0.0
        aw, switching = "none", None
    else:
        f0 = f1 = f2 = f3 = ki = xi = ff = 0.0
        law = ctrl.terms
        switching = law.switching
        b4, ibtb = law.b4, law.inv_btb
        # The law reads z only as L.z, zeta_z.z and z4: folded with T, three dot products over s.
        L0, L1, L2, L3 = _rows(law.L @ T)
        M = float(law.M)
        zz0, zz1, zz2, zz3 = _rows(law.zeta_z @ T)
        c0, c1, c2, c3 = _rows(T[3])
        # z4 = c3 s4 in both coordinate systems (phase_transform; the identity): sigma = b4 c3 s4 + zeta
        assert c0 == c1 == c2 == 0.0
        bc3 = b4 * c3
        zu = float(law.zeta_u)
        use_ude = law.use_ude
        clim = law.voltage_limit
        aw = law.anti_windup
        k, it = float(law.k), float(law.inv_tau)
        zeta, integ = float(ctrl.zeta), float(ctrl.integral)
        last_sigma = float(ctrl.last_sigma)
        z_m = reference_response(*law.reference_step, np.asarray(ctrl.z_m, dtype=np.float64), u_ms)
    changes = {math.ceil(t / Ts - 1e-9): g for t, g in sc.gain_changes}
    delay = sc.delay_steps
    pending = [0.0] * delay
    head = 0
    # per step, stored in place (cheaper than comparing for the maxima each step)
    ys, sigmas, vs, u_ns = ([0.0] * steps for _ in range(4))
    ss: list[tuple[float, float, float, float]] = []
    voltage, rates, switch = ude_voltage, integrator_rates, switching_voltage  # locals: no global lookup per step
    tip_only = record == "tip"
    next_change = min(changes, default=steps)
    for i, u_m, d0, d1, d2, d3 in zip(range(steps), ums, d0s, d1s, d2s, d3s):
        if i == next_change:
            g = changes.pop(i)
            next_change = min(changes, default=steps)
            if use_ude:
                integ = float(bumpless_integral(k, it, g.k, 1.0 / g.tau, last_sigma, integ))
            k, it = g.k, 1.0 / g.tau
        # measure (PlantSimulator.measure): the encoders, quantised
        if physical:
            q0, q1 = x0, x1
            if res:
                # round half to even (np.round) without a call: exact for |x| < 2**51 counts
                q0 = (q0 / res + _RINT - _RINT) * res
                q1 = (q1 / res + _RINT - _RINT) * res
            # velocities: the filtered derivative (FilteredDerivative.step)
            bq0, bq1 = b00 * q0, b10 * q1
            v0 = bq0 + w00
            w00 = w01 - a01 * v0
            w01 = -bq0 - a02 * v0
            v1 = bq1 + w10
            w10 = w11 - a11 * v1
            w11 = -bq1 - a12 * v1
            s0, s1, s2, s3 = q0, q1, v0, v1
        else:
            s0, s1, s2, s3 = x0, x1, x2, x3
            if res:
                s0 = (s0 / res + _RINT - _RINT) * res
                s1 = (s1 / res + _RINT - _RINT) * res
                s2 = (s2 / res + _RINT - _RINT) * res
                s3 = (s3 / res + _RINT - _RINT) * res
        if record and not tip_only:
            ss.append((s0, s1, s2, s3))
        if sf:  # StateFeedbackController.step: x_d = [u_m, 0, 0, 0], plus Ki xi with integral action
            u_raw = f0 * (ff * u_m - s0) - f1 * s1 - f2 * s2 - f3 * s3 + ki * xi
            u = u_raw if clim is None else clim if u_raw > clim else -clim if u_raw < -clim else u_raw
            if ki and u == u_raw:
                xi += Ts * (u_m - s0 - s1)
            sigma = 0.0
        else:
            # control (UdeSlidingModeController.step): the same two formulas
            sigma = bc3 * s3 + zeta
            u_eq, u_n = voltage(s0 * L0 + s1 * L1 + s2 * L2 + s3 * L3, u_m, sigma, integ, M, k, it, ibtb, use_ude)
            if switching is not None:
                u_n = switch(sigma, ibtb, *switching)
            u_raw = u_eq + u_n
            u_ns[i] = u_n
            u = u_raw if clim is None else clim if u_raw > clim else -clim if u_raw < -clim else u_raw
            zeta_dot = (s0 * zz0 + s1 * zz1 + s2 * zz2 + s3 * zz3) + zu * u_m
            zeta_dot, int_dot = rates(aw, zeta_dot, sigma, u_raw, u, ibtb)
            zeta += Ts * zeta_dot
            integ += Ts * int_dot
        last_sigma = sigma
        ys[i] = x0 + x1 * tip1
        sigmas[i] = sigma
        # the command reaches the plant delay samples later (PlantSimulator.step)
        if delay:
            pending[head], u = u, pending[head]
            head = (head + 1) % delay
        v = u if vlim is None else vlim if u > vlim else -vlim if u < -vlim else u
        vs[i] = v
        x0, x1, x2, x3 = (
            x0 * p00 + x1 * p01 + x2 * p02 + x3 * p03 + v * g0 + d0,
            x0 * p10 + x1 * p11 + x2 * p12 + x3 * p13 + v * g1 + d1,
            x0 * p20 + x1 * p21 + x2 * p22 + x3 * p23 + v * g2 + d2,
            x0 * p30 + x1 * p31 + x2 * p32 + x3 * p33 + v * g3 + d3,
        )
    y, sig, vv = np.array(ys), np.array(sigmas), np.array(vs)
    e = y - z_m[:, 0]
    sq, max_e, max_s, max_u = (
        float(e @ e),
        float(np.max(np.abs(e))),
        float(np.max(np.abs(sig))),
        float(np.max(np.abs(vv))),
    )
    at_limit = 0 if vlim is None else int(np.count_nonzero(np.abs(vv) >= vlim))
    final_e = float(np.max(np.abs(e[steps - tail :])))
    rec: dict[str, list[Any]] = {}
    if tip_only:
        rec = {"t": (np.arange(steps) * Ts).tolist(), "y": ys, "y_m": z_m[:, 0].tolist(), "u": vs}
    elif record:
        rec = {
            "t": (np.arange(steps) * Ts).tolist(),
            "y": ys,
            "y_m": z_m[:, 0].tolist(),
            "u": vs,
            "sigma": sigmas,
            "e_hat": [-x for x in u_ns],
            "z": (np.array(ss, dtype=np.float64) @ T.T).tolist(),
            "z_m": z_m.tolist(),
        }
    return (sq, max_e, max_s, max_u, float(at_limit), float(steps), final_e), rec
