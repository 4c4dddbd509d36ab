"""Full-state feedback on ``s = [theta, alpha, theta_dot, alpha_dot]``, as the Quanser courseware
teaches it for this rig: the lab's own controller, to put beside the UDE sliding-mode law.

    u = K (x_d - s),     x_d = [r, 0, 0, 0]

with ``r`` the tip-angle set-point (the command ``u_m`` of a unit-DC reference model): at rest
``theta = r`` and ``alpha = 0``, so the tip is at ``r`` too. The plant has an integrator in theta
(the first column of A is zero), so a constant set-point is reached without a feed-forward term
(without a disturbance). ``K`` comes from the nominal model, by pole placement
(:func:`place_gain`; the courseware's dominant pair at wn = 20 rad/s, zeta = 0.6 and poles at
-30 and -40 rad/s by default) or LQR (:func:`lqr_gain`). The velocities are the package's filtered
derivative, the same as the sliding-mode law's; the command is clipped to the same limit. The law
has no state, so it cannot wind up.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.linalg import solve_continuous_are

from flexjoint_ros.core.controller import ControlStep
from flexjoint_ros.core.linalg import rows_times
from flexjoint_ros.core.model import QuanserParams, phase_transform, physical_state_space, pole_spec
from flexjoint_ros.core.validate import finite_positive
from flexjoint_ros.errors import ParameterError

FloatArray = NDArray[np.float64]

__all__ = [
    "COURSEWARE_POLES",
    "INTEGRAL_POLE",
    "StateFeedbackController",
    "ackermann",
    "design_poles",
    "lqr_gain",
    "place_gain",
    "place_integral_gain",
]

#: wn = 20 rad/s, zeta = 0.6: -12 +/- 16j; and -30, -40 rad/s (setup_srv02_exp05_rotflex.m)
COURSEWARE_POLES: tuple[complex, ...] = (complex(-12.0, 16.0), complex(-12.0, -16.0), -30.0 + 0j, -40.0 + 0j)


def design_poles(spec: Sequence[float]) -> tuple[complex, ...]:
    """``[wn, zeta, p3, p4]`` (the courseware's way of saying them) to the four poles: the pair
    ``-zeta wn +/- j wn sqrt(1 - zeta^2)`` (``0 < zeta < 1``) and ``-p3``, ``-p4``."""
    return pole_spec(spec, name="feedback_poles", complex_pair=True)


def place_gain(A: ArrayLike, B: ArrayLike, poles: Sequence[complex]) -> FloatArray:
    """``K`` with ``eig(A - B K) = poles``: four poles in the left half-plane, complex ones in
    conjugate pairs, all distinct (one input places each pole once)."""
    p = np.asarray(poles, dtype=np.complex128)
    if p.shape != (4,) or not np.all(np.isfinite(p)):
        msg = f"poles: need 4 finite values, got {list(poles)!r}"
        raise ParameterError(msg)
    if np.any(p.real >= 0.0):
        msg = f"poles: each must be in the left half-plane (real part < 0), got {list(poles)!r}"
        raise ParameterError(msg)
    if not np.allclose(np.sort_complex(p), np.sort_complex(p.conj())):
        msg = f"poles: complex poles come in conjugate pairs, got {list(poles)!r}"
        raise ParameterError(msg)
    if len({complex(round(v.real, 9), round(v.imag, 9)) for v in p}) != 4:
        msg = f"poles: one input places each pole once: they must be distinct, got {list(poles)!r}"
        raise ParameterError(msg)
    return ackermann(A, B, p)


def ackermann(A: ArrayLike, B: ArrayLike, poles: ArrayLike) -> FloatArray:
    """``K`` with ``eig(A - B K) = poles`` for one input, by Ackermann's formula
    ``K = e_n' W^-1 p(A)`` (``W = [B, AB, ..., A^(n-1) B]``, ``p`` the poles' polynomial). Exact for a
    single input, where the placement is unique; scipy's ``place_poles`` gives the same K here to
    2e-14 and costs 0.7 s of import (scipy.signal) on every start of a node or a command."""
    A = np.asarray(A, dtype=np.float64)
    b = np.asarray(B, dtype=np.float64).reshape(-1)
    n = len(b)
    W = np.empty((n, n))
    col = b
    for i in range(n):
        W[:, i] = col
        col = A @ col
    if np.linalg.matrix_rank(W) < n:
        msg = "the pair (A, B) is not controllable: its poles cannot all be placed"
        raise ParameterError(msg)
    c = np.real(np.poly(np.asarray(poles, dtype=np.complex128)))
    P = np.zeros((n, n))
    for ci in c:  # Horner: p(A) = (((A + c1) A + c2) A + ...) + cn
        P = P @ A + ci * np.eye(n)
    K: FloatArray = np.linalg.solve(W.T, np.eye(n)[-1]) @ P
    return K


#: The integrator's own pole beside the courseware's four (rad/s, as -p): between the dominant pair's
#: decay (12 rad/s) and the next pole (30). On the +/-20 degree square (40 % uncertainty, no
#: disturbance) 4 rad/s settles in 1.09 s, 8 in 0.60 s, 15 in 0.34 s (the plain loop's 0.35 s),
#: none past the limit (flexjoint compare's scenario).
INTEGRAL_POLE = 15.0


def place_integral_gain(
    A: ArrayLike, B: ArrayLike, poles: Sequence[complex], integral_pole: float = INTEGRAL_POLE
) -> tuple[FloatArray, float]:
    """``(K, Ki)`` of the servo form ``u = -K s + Ki xi`` with ``xi_dot = r - (theta + alpha)``: the
    usual remedy for state feedback's steady offset under a disturbance (integral action on the tip
    error, as LQI), by pole placement on the augmented system ``[[A, 0], [-C, 0]]``, ``[B; 0]``: its
    five poles are ``poles`` and ``-integral_pole``. The set-point enters through the integral only:
    with the feed-forward ``K x_d`` as well the zero it adds took the step 34-50 % past the set-point."""
    finite_positive("integral_pole", integral_pole, " rad/s")
    A = np.asarray(A, dtype=np.float64)
    B = np.asarray(B, dtype=np.float64)
    Aa = np.zeros((5, 5))
    Aa[:4, :4] = A
    Aa[4, :2] = -1.0  # xi_dot = r - theta - alpha
    Ba = np.append(B, 0.0).reshape(-1, 1)
    p = np.append(np.asarray(poles, dtype=np.complex128), -integral_pole)
    Ka = ackermann(Aa, Ba, p)  # u = -Ka [s; xi]: K = Ka[:4], Ki = -Ka[4]
    return np.asarray(Ka[:4], dtype=np.float64), float(-Ka[4])


def lqr_gain(A: ArrayLike, B: ArrayLike, Q: ArrayLike, R: float) -> FloatArray:
    """The LQR gain ``K = R^-1 B' P`` of ``J = integral(s'Q s + R u^2)``; ``Q`` (4 x 4 or its diagonal)
    symmetric positive semi-definite, ``R > 0``."""
    R = finite_positive("R", R)
    Qm = np.asarray(Q, dtype=np.float64)
    if Qm.shape == (4,):
        Qm = np.diag(Qm)
    if Qm.shape != (4, 4) or not np.all(np.isfinite(Qm)) or not np.allclose(Qm, Qm.T):
        msg = f"Q: need a symmetric 4 x 4 matrix or 4 diagonal entries, got shape {Qm.shape}"
        raise ParameterError(msg)
    if np.min(np.linalg.eigvalsh(Qm)) < -1e-12:
        msg = "Q: must be positive semi-definite"
        raise ParameterError(msg)
    A = np.asarray(A, dtype=np.float64)
    B2 = np.asarray(B, dtype=np.float64).reshape(-1, 1)
    P = solve_continuous_are(A, B2, Qm, np.array([[R]]))
    K: FloatArray = (B2.T @ P)[0] / R
    return K


class StateFeedbackController:
    """``u = K (x_d - s)`` at sample time ``sample_time``, for one loop or a batch (``batch``).

    It takes the phase variables ``z`` the runtimes and the sampled loop give every law and
    maps them back with the nominal model's ``T`` (exact: ``s = T^-1 z``). ``K`` is in
    ``s``; by default the courseware's poles on the nominal model.
    """

    law = "state_feedback"

    def __init__(
        self,
        nominal: QuanserParams,
        *,
        sample_time: float,
        gain: ArrayLike | None = None,
        voltage_limit: float | None = None,
        batch: int | None = None,
        integral_gain: float | None = None,
    ) -> None:
        self.Ts = finite_positive("sample_time", sample_time, " s")
        if integral_gain is not None and not math.isfinite(integral_gain):
            msg = f"integral_gain must be finite, got {integral_gain!r}"
            raise ParameterError(msg)
        self.Ki = integral_gain
        self.law = "state_feedback" if integral_gain is None else "state_feedback_i"
        self.xi: FloatArray | float = 0.0
        if voltage_limit is not None:
            voltage_limit = finite_positive("voltage_limit", voltage_limit, " V")
        self.voltage_limit = voltage_limit
        self.batch = batch
        A, B = physical_state_space(nominal)
        K = place_gain(A, B, COURSEWARE_POLES) if gain is None else np.asarray(gain, dtype=np.float64)
        if K.shape != (4,) or not np.all(np.isfinite(K)):
            msg = f"gain: need 4 finite values (theta, alpha, theta_dot, alpha_dot), got {K!r}"
            raise ParameterError(msg)
        self.K = K
        T = phase_transform(nominal)
        # u = K x_d - K T^-1 z: one dot product over z (x_d = [r, 0, 0, 0]: K x_d = K[0] r)
        self._Kz = np.linalg.solve(T.T, K)
        self.tip_to_z = T[:, 0]
        """``x_d = [r, 0, 0, 0]`` in phase variables is ``r * tip_to_z``."""

    def reset(self, z0: ArrayLike, z_m0: ArrayLike | None = None, **_: object) -> None:
        """The integral of the tip error (with integral action) back to 0; without it the law has no
        state (the sliding-mode law's arguments are taken)."""
        self.xi = 0.0 if self.batch is None else np.zeros(self.batch)

    def set_estimate(self, e_hat: float | FloatArray) -> None:
        """No estimator: nothing to set."""

    def step(self, z: ArrayLike, u_m: float | FloatArray) -> ControlStep:
        z = np.asarray(z, dtype=np.float64)
        if self.Ki is None:
            u_raw = self.K[0] * np.asarray(u_m) - rows_times(z, self._Kz)
        else:  # the servo form u = -K s + Ki xi: the integral carries the set-point (no feed-forward)
            u_raw = self.Ki * self.xi - rows_times(z, self._Kz)
        if self.voltage_limit is None:
            u = u_raw
        elif self.batch is None:
            u_raw = float(u_raw)
            u = min(max(u_raw, -self.voltage_limit), self.voltage_limit)
        else:
            u = np.clip(u_raw, -self.voltage_limit, self.voltage_limit)
        if self.Ki is not None:
            # forward Euler on the tip error (z1 = theta + alpha), frozen while the command is clipped
            # (conditional integration: no wind-up)
            self.xi = self.xi + self.Ts * (np.asarray(u_m) - z[..., 0]) * (u == u_raw)
            if self.batch is None:
                self.xi = float(self.xi)
        zero = 0.0 * u_raw
        z_d = np.multiply.outer(np.asarray(u_m, dtype=np.float64), self.tip_to_z)
        if self.batch is not None and z_d.ndim == 1:
            z_d = np.broadcast_to(z_d, (self.batch, 4))
        return ControlStep(u, zero, zero, u_raw, zero, z_d, u_raw)
