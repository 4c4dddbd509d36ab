"""The paper's continuous-time closed loop (Sections V-VI).

Two ways to the same trajectory:

* :func:`simulate_exact`: without a voltage limit and with a step command the
  loop is linear and time-invariant once ``sin wt``, ``cos wt`` (the
  disturbance, as an oscillator) and ``u_m`` are states: 13 states, advanced
  from sample to sample by one matrix exponential, the samples by doubling
  (``X[n:2n] = X[:n] Phi^n'``). Exact up to rounding, and about a hundred times
  faster than integrating. ``flexjoint paper`` uses it.
* :func:`simulate_continuous`: integrates plant, reference model, zeta and the
  integral of sigma with an adaptive high-order Runge-Kutta method
  (``dynamics(t, x, u, params)`` in the manner of python-control's nlsys);
  any command, and the voltage limit. The tests hold the two together.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from scipy.integrate import solve_ivp

from flexjoint_ros.core.command import Command
from flexjoint_ros.core.linalg import expm, one_blas_thread
from flexjoint_ros.core.model import PhaseModel, ReferenceModel
from flexjoint_ros.core.plant import Disturbance
from flexjoint_ros.errors import SimulationError

FloatArray = NDArray[np.float64]

__all__ = ["ContinuousLoop", "ContinuousResult", "closed_loop_dynamics", "simulate_continuous", "simulate_exact"]


# --------------------------------------------------------------------------- continuous


@dataclass(frozen=True)
class ContinuousLoop:
    """Parameters of the continuous closed loop; ``x = [z(4), z_m(4), zeta, integral]``.

    The disturbance enters the input channel through the *nominal* input
    vector, ``b d(t)`` (Assumption 1: ``d = B v``), as the brief's reference
    figures take it; through the perturbed ``b`` the error grows by ``1 + uncertainty``.
    """

    plant: PhaseModel  # the true plant
    nominal: PhaseModel  # the controller's model
    reference: ReferenceModel
    k: float
    tau: float
    disturbance: Disturbance
    use_ude: bool = True
    voltage_limit: float | None = None
    # Derived in __post_init__: the loop's matrices (not arguments).
    _s_x: FloatArray = field(init=False, repr=False, compare=False)
    _K_x: FloatArray = field(init=False, repr=False, compare=False)
    _K_m: float = field(init=False, repr=False, compare=False)
    _F: FloatArray = field(init=False, repr=False, compare=False)
    _G_m: FloatArray = field(init=False, repr=False, compare=False)
    _G_v: FloatArray = field(init=False, repr=False, compare=False)
    _G_d: FloatArray = field(init=False, repr=False, compare=False)
    _u_n_x: FloatArray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        b4 = self.nominal.b4
        L = (np.asarray(self.nominal.a) - np.asarray(self.reference.am)) / b4
        # sigma = s_x . x ; u = K_x . x + K_m u_m (before saturation)
        s_x = np.zeros(10)
        s_x[3], s_x[8] = b4, 1.0
        ude = 1.0 if self.use_ude else 0.0
        K_x = -np.concatenate([L, np.zeros(6)]) - (self.k / b4**2) * s_x
        K_x = K_x - ude / (self.tau * b4**2) * (s_x + self.k * np.eye(10)[9])
        F = np.zeros((10, 10))  # everything but the voltage
        F[:4, :4] = self.plant.A
        F[4:8, 4:8] = self.reference.A
        F[8, :4] = -b4 * np.asarray(self.reference.am)
        F[9] = s_x
        G_m = np.zeros(10)  # u_m
        G_m[4:8] = self.reference.B
        G_m[8] = -b4 * self.reference.bm4
        G_v = np.zeros(10)
        G_v[:4] = self.plant.B
        G_d = np.zeros(10)
        G_d[:4] = self.nominal.B
        for name, val in (
            ("s_x", s_x),
            ("K_x", K_x),
            ("K_m", self.reference.bm4 / b4),
            ("F", F),
            ("G_m", G_m),
            ("G_v", G_v),
            ("G_d", G_d),
            ("u_n_x", -ude / (self.tau * b4**2) * (s_x + self.k * np.eye(10)[9])),
        ):
            object.__setattr__(self, "_" + name, val)

    def voltage(self, x: FloatArray, u_m: float | FloatArray) -> FloatArray:
        """The applied voltage (saturated if a limit is set); ``x`` is (10,) or (T, 10)."""
        u = x @ self._K_x + self._K_m * np.asarray(u_m)
        if self.voltage_limit is not None:
            u = np.clip(u, -self.voltage_limit, self.voltage_limit)
        return u

    def sigma(self, x: FloatArray) -> FloatArray:
        return x @ self._s_x

    def u_n(self, x: FloatArray) -> FloatArray:
        return x @ self._u_n_x


def closed_loop_dynamics(t: float, x: FloatArray, u: float, params: ContinuousLoop) -> FloatArray:
    """``x_dot`` of the continuous loop for command ``u = u_m``."""
    p = params
    return p._F @ x + p._G_m * u + p._G_v * float(p.voltage(x, u)) + p._G_d * float(p.disturbance(t))


@dataclass(frozen=True)
class ContinuousResult:
    t: FloatArray
    z: FloatArray  # (T, 4)
    z_m: FloatArray  # (T, 4)
    u: FloatArray
    sigma: FloatArray
    e_hat: FloatArray

    @property
    def tracking_error(self) -> FloatArray:
        return self.z[:, 0] - self.z_m[:, 0]

    def metrics(self) -> dict[str, float]:
        e = self.tracking_error
        return {
            "rms_tracking_error": float(np.sqrt(np.mean(e**2))),
            "max_abs_tracking_error": float(np.max(np.abs(e))),
            "max_abs_sigma": float(np.max(np.abs(self.sigma))),
            "max_abs_voltage": float(np.max(np.abs(self.u))),
        }


def simulate_continuous(
    loop: ContinuousLoop,
    *,
    duration: float,
    dt_out: float = 1e-3,
    command: Callable[[float], float] | None = None,
    rtol: float = 1e-10,
    atol: float = 1e-12,
) -> ContinuousResult:
    """Integrate the loop from ``z = z_m = 0`` (the paper's initial state).

    ``command`` is ``u_m(t)``, a unit step by default.
    """
    if command is None:
        command = Command()
    n_out = round(duration / dt_out) + 1
    t_eval = np.arange(n_out) * dt_out
    x0 = np.zeros(10)
    x0[8] = -loop.nominal.b4 * x0[3]  # zeta(0) = -b'z(0): sigma(0) = 0
    # A step command jumps at t = 0 only, so the right-hand side is smooth on (0, T].
    sol = solve_ivp(
        lambda t, x: closed_loop_dynamics(t, x, command(t), loop),
        (0.0, t_eval[-1]),
        x0,
        method="DOP853",
        t_eval=t_eval,
        rtol=rtol,
        atol=atol,
    )
    if not sol.success:
        msg = f"integration failed: {sol.message}"
        raise SimulationError(msg)
    X = sol.y.T
    u_m = np.array([command(t) for t in sol.t])
    return ContinuousResult(sol.t, X[:, :4], X[:, 4:8], loop.voltage(X, u_m), loop.sigma(X), -loop.u_n(X))


def augmented_matrix(loop: ContinuousLoop) -> FloatArray:
    """The 13 x 13 generator of ``[x(10), sin wt, cos wt, u_m]``: a constant ``u_m`` is the
    last state, its size set by the initial state (no voltage limit)."""
    if loop.voltage_limit is not None:
        msg = "the voltage limit makes the loop nonlinear: simulate_continuous integrates it"
        raise SimulationError(msg)
    p, w = loop, loop.disturbance.omega
    F = np.zeros((13, 13))
    F[:10, :10] = p._F + np.outer(p._G_v, p._K_x)
    F[:10, 10] = p._G_d * p.disturbance.amplitude
    F[:10, 12] = p._G_m + p._G_v * p._K_m
    F[10, 11], F[11, 10] = w, -w
    return F


def simulate_exact(
    loop: ContinuousLoop,
    *,
    duration: float,
    dt_out: float = 1e-3,
    command: Command | None = None,
) -> ContinuousResult:
    """The loop from ``z = z_m = 0`` at the samples ``i * dt_out``, exactly (see the module doc).

    ``command`` must be a step (the paper's); other shapes and a voltage limit
    are :func:`simulate_continuous`'s.
    """
    command = Command() if command is None else command
    if command.shape != "step":
        msg = f"simulate_exact takes a step command (a constant u_m), got {command.shape!r}: use simulate_continuous"
        raise SimulationError(msg)
    n_out = round(duration / dt_out) + 1
    x0 = np.zeros(13)
    x0[8] = -loop.nominal.b4 * x0[3]  # zeta(0) = -b'z(0): sigma(0) = 0
    x0[11], x0[12] = 1.0, command.amplitude  # cos 0, u_m
    Phi = expm(augmented_matrix(loop) * dt_out)
    X = np.empty((n_out, 13))
    X[0] = x0
    done, P = 1, Phi  # P = Phi^done
    with one_blas_thread():  # products of this size are faster on one thread, and leave none spinning
        while done < n_out:
            take = min(done, n_out - done)
            X[done : done + take] = X[:take] @ P.T
            done += take
            P = P @ P
    t = np.arange(n_out, dtype=np.float64) * dt_out
    x, u_m = X[:, :10], X[:, 12]
    return ContinuousResult(t, x[:, :4], x[:, 4:8], loop.voltage(x, u_m), loop.sigma(x), -loop.u_n(x))
