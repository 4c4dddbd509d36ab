"""The sliding-mode controller with an uncertainty and disturbance estimator (UDE).

Shendge & Suryawanshi (WCECS 2011), eqs. 9-25, with the signs the text
extraction lost restored (see the README)::

    sigma    = b'z + zeta,            zeta_dot = -b'A_m z - b'B_m u_m,   zeta(0) = -b'z(0)
    u_eq     = -L z + M u_m - k sigma / (b'b)
    u_n      = -(sigma + k * integral(sigma)) / (tau b'b)
    u        = u_eq + u_n,            e_hat = -u_n

with ``b = B = [0, 0, 0, b4]`` (so ``b'b = b4**2``), ``L = (a - a_m)/b4`` and
``M = bm4/b4``. In discrete time at a sample time ``Ts`` the voltage is held
between samples and ``zeta`` and ``integral(sigma)`` advance by forward Euler;
the reference model advances exactly (its ZOH discretisation).

Actuator limit (``voltage_limit``): the command is clipped to +/- the limit,
and the integrators are kept from winding up while it is clipped
(``anti_windup``):

* ``"back_calculation"`` (default with a limit): ``zeta`` is corrected by the
  clipped excess, ``zeta_dot += b'b (u - sat(u))``. Then
  ``sigma_dot = b'b (e + u_n) - k sigma`` holds whether or not the amplifier
  saturates: sigma and its integral see the disturbance only, never the
  missing voltage, so neither winds up, and after saturation the tracking
  error decays with the reference model's own poles (the "conditioning"
  of Hanus et al., 1987, applied to the surface's integrator).
* ``"conditional"``: ``zeta`` and ``integral(sigma)`` are frozen while the
  command is clipped (conditional integration / clamping).
* ``"integral"``: only ``integral(sigma)`` is frozen while clipped; ``zeta``
  goes on, so sigma keeps the deficit and the loop recovers the reference
  trajectory after saturation, while the UDE's own integrator cannot wind up.
* ``"none"``: clipped, integrators unchanged (the law as printed).

The paper's example keeps the unlimited law (``voltage_limit=None``).

Resume after a gap (:meth:`UdeSlidingModeController.reset` with ``recover``): the law
never reads ``z_m``; with sigma at 0 it makes the plant obey the model's dynamics *from
its own state*. After a gap that state can be far from rest (the joint coasting at
3 rad/s, the arm ringing), and the model's slow poles turn it into a long excursion: a
0.2 s stall mid-move took the tip 2.5 times the step past the set-point. So the model
restarts *at rest*: at its equilibrium for the present command where it has one (a
unit-DC model: at the set-point), else (the paper's, a rate command) at the joint's
angle; and for ``recovery_time`` the error to it,
``e = z - z_m``, is made to decay with fast real poles instead of the model's own: in the
paper's terms the surface's integrator and the equivalent control get the terms

    zeta_dot += -b4 w (a_r - a_m) . e,      u_eq += w (a_r - a_m) . e / b4

(``a_r`` the last row of ``prod(s + p_i)`` over ``recovery_poles``, by default ``(s + 30)^4``), which make
``sigma = b'e + zeta'`` with ``zeta'_dot = -b'A_r e``: at sigma = 0, ``e_dot = A_r e``. The
weight ``w`` goes from 1 to 0 over the last third of the recovery, when e has decayed,
so the hand-back to the paper's law is bumpless; outside a recovery the terms are not
computed at all (the law is the paper's, bit for bit).

A gain change (:meth:`UdeSlidingModeController.set_gains`) is bumpless: ``integral(sigma)`` is
re-initialised so that the voltage of the next step, computed from the same
sigma, is the one the old gains would have given; from there the new error
dynamics (poles ``-k``, ``-1/tau``) take over. ``zeta`` and ``z_m`` are kept.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, TypeVar, cast

import numpy as np
from numpy.typing import ArrayLike, NDArray

from flexjoint_ros.core.linalg import expm, rows_times
from flexjoint_ros.core.model import PhaseModel, ReferenceModel
from flexjoint_ros.core.validate import finite_positive
from flexjoint_ros.errors import ParameterError, StabilityError

FloatArray = NDArray[np.float64]
Num = FloatArray | float  # one loop or a batch
N = TypeVar("N", FloatArray, float)  # the same kind out as in

__all__ = [
    "ANTI_WINDUP",
    "ControlStep",
    "Gains",
    "LawTerms",
    "UdeSlidingModeController",
    "bumpless_integral",
    "discretize_zoh",
    "integrator_rates",
    "switching_voltage",
    "ude_voltage",
]

ANTI_WINDUP = ("back_calculation", "conditional", "integral", "none")


@dataclass(frozen=True)
class Gains:
    """Controller gains, validated on construction.

    ``k`` (1/s) is the sliding-surface pole, ``tau`` (s) the UDE filter time
    constant; the error dynamics have eigenvalues ``-k`` and ``-1/tau`` (eq. 37).
    With a ``sample_time`` the gains must also suit that sample time: each error
    pole ``p`` advanced by forward Euler lands at ``1 - p*Ts``, which diverges at
    ``p*Ts = 2``; we refuse ``p*Ts > 1`` (``tau < Ts`` or ``k > 1/Ts``), where the
    discrete pole turns negative and the loop rings.
    """

    k: float
    tau: float
    sample_time: float | None = None

    def __post_init__(self) -> None:
        k = finite_positive("k", self.k, " 1/s")
        tau = finite_positive("tau", self.tau, " s")
        object.__setattr__(self, "k", k)
        object.__setattr__(self, "tau", tau)
        if self.sample_time is None:
            return
        ts = finite_positive("sample_time", self.sample_time, " s")
        object.__setattr__(self, "sample_time", ts)
        if tau < ts * (1.0 - 1e-12):
            msg = (
                f"tau={tau:g} s is below the sample time Ts={ts:g} s: the discrete UDE "
                f"estimator needs tau >= Ts (its pole 1 - Ts/tau = {1 - ts / tau:.3g} "
                f"rings, and diverges from tau = Ts/2)"
            )
            raise StabilityError(msg)
        if k * ts > 1.0 + 1e-12:
            msg = (
                f"k={k:g} 1/s is above 1/Ts={1 / ts:g} 1/s for the sample time Ts={ts:g} s: "
                f"the discrete sliding-surface pole 1 - k*Ts = {1 - k * ts:.3g} rings, "
                f"and diverges from k = 2/Ts"
            )
            raise StabilityError(msg)


def discretize_zoh(A: ArrayLike, B: ArrayLike, Ts: float) -> tuple[FloatArray, FloatArray]:
    """Exact zero-order-hold discretisation of ``x_dot = A x + B u`` (single input)."""
    A = np.asarray(A, dtype=np.float64)
    B = np.asarray(B, dtype=np.float64)
    n = A.shape[-1]
    M = np.zeros((*A.shape[:-2], n + 1, n + 1))
    M[..., :n, :n] = A
    M[..., :n, n] = B
    E = expm(M * Ts)
    return E[..., :n, :n], E[..., :n, n]


def bumpless_integral(k0: Num, it0: Num, k1: Num, it1: Num, sigma: Num, integral: Num) -> Num:
    """The integral of sigma after a change (k0, 1/tau0) -> (k1, 1/tau1) that keeps the
    gain-dependent voltage ``k sigma + (sigma + k I) / tau`` (over b'b) at ``sigma``."""
    # k0 s + (s + k0 I0) it0 = k1 s + (s + k1 I1) it1, solved for I1
    total = k0 * sigma + (sigma + k0 * integral) * it0
    return ((total - k1 * sigma) / it1 - sigma) / k1


def ude_voltage(
    Lz: N, u_m: Num, sigma: N, integral: Num, M: float, k: Num, inv_tau: Num, inv_btb: float, use_ude: bool
) -> tuple[N, N]:
    """``(u_eq, u_n)`` of eqs. 13 and 25 for ``Lz = L . z``: the one definition of the law,
    for the arrays of :meth:`UdeSlidingModeController.step` and the floats of ``core/scalar.py``."""
    u_eq = -Lz + M * u_m - k * inv_btb * sigma
    u_n = -(sigma + k * integral) * (inv_tau * inv_btb) if use_ude else 0.0 * sigma
    return cast(N, u_eq), cast(N, u_n)  # arrays if any term is one (a batch's sigma always is)


def switching_voltage(sigma: N, inv_btb: float, eta: float, phi: float) -> N:
    """The classical sliding-mode switching term with a boundary layer, ``-eta sat(s / phi)`` with
    ``s = sigma / b'b`` (V s: ``s_dot = -k s + u_n + e``): ``eta`` (V) must exceed the matched
    uncertainty and disturbance; inside the layer it is a proportional term ``-(eta/phi) s``."""
    x = sigma * (inv_btb / phi)
    return cast(N, -eta * (np.clip(x, -1.0, 1.0) if isinstance(x, np.ndarray) else min(max(x, -1.0), 1.0)))


def integrator_rates(anti_windup: str, zeta_dot: N, sigma: N, u_raw: N, u: N, inv_btb: float) -> tuple[N, N]:
    """``(zeta_dot, integral_dot)`` given the clipped ``u`` (the module doc's anti-wind-up modes);
    unclipped (``u == u_raw``) every mode gives ``(zeta_dot, sigma)`` exactly."""
    if anti_windup == "back_calculation":
        # sigma_dot then sees the disturbance, not the missing voltage
        return zeta_dot + (u_raw - u) / inv_btb, sigma
    if anti_windup == "none":
        return zeta_dot, sigma
    free = u == u_raw
    if anti_windup == "conditional":
        return zeta_dot * free, sigma * free
    return zeta_dot, sigma * free  # integral


@dataclass(frozen=True)
class LawTerms:
    """The constants of :meth:`UdeSlidingModeController.step`, for a loop written out in floats."""

    b4: float
    inv_btb: float
    L: FloatArray
    M: float
    zeta_z: FloatArray
    """``zeta_dot = zeta_z . z + zeta_u u_m``"""
    zeta_u: float
    k: FloatArray | float
    inv_tau: FloatArray | float
    use_ude: bool
    voltage_limit: float | None
    anti_windup: str
    switching: tuple[float, float] | None
    """``(eta, phi)`` of the boundary-layer switching term in place of the UDE (law smc_bl), or None."""
    reference_step: tuple[FloatArray, FloatArray]
    """``(Ad, Bd)``: the reference model per sample, ``z_m' = Ad z_m + Bd u_m``."""


@dataclass(slots=True)
class ControlStep:
    """What one step computed; arrays have the controller's batch shape.

    Not frozen: a frozen dataclass costs about 1.5 us more per step to build.
    """

    u: FloatArray | float
    """The command, clipped to the voltage limit when there is one."""
    sigma: FloatArray | float
    e_hat: FloatArray | float
    u_eq: FloatArray | float
    u_n: FloatArray | float
    z_m: FloatArray
    u_unclipped: FloatArray | float = 0.0
    """u_eq + u_n before the limit."""


class UdeSlidingModeController:
    """The discrete UDE sliding-mode controller, for one loop or a batch.

    ``gains`` is one :class:`Gains` (one loop, or the same gains for every loop
    of a batch) or a sequence of them (one per loop). All must carry the same
    ``sample_time``. ``batch`` is the number of loops; ``None`` means one loop
    with scalar outputs.
    """

    def __init__(
        self,
        plant: PhaseModel,
        reference: ReferenceModel,
        gains: Gains | Sequence[Gains],
        *,
        batch: int | None = None,
        use_ude: bool = True,
        voltage_limit: float | None = None,
        anti_windup: str = "back_calculation",
        recovery_poles: Sequence[float] = (30.0, 30.0, 30.0, 30.0),
        recovery_time: float = 2.0,
        switching: tuple[float, float] | None = None,
    ) -> None:
        if switching is not None:
            if use_ude:
                msg = "switching (the boundary-layer term) replaces the UDE: give use_ude=False with it"
                raise ParameterError(msg)
            switching = (finite_positive("eta", switching[0], " V"), finite_positive("phi", switching[1], " V s"))
        self.switching = switching
        if voltage_limit is not None:
            voltage_limit = finite_positive("voltage_limit", voltage_limit, " V")
        if anti_windup not in ANTI_WINDUP:
            msg = f"anti_windup={anti_windup!r} is not one of {list(ANTI_WINDUP)}"
            raise ParameterError(msg)
        self.voltage_limit = voltage_limit
        self.anti_windup = anti_windup
        self.plant = plant
        self.use_ude = use_ude
        self.batch = batch
        self._b4 = plant.b4
        self._inv_btb = 1.0 / plant.b4**2
        self.Ts: float = self._check(gains)[1]
        poles = [finite_positive("recovery_poles", q, " rad/s") for q in recovery_poles]
        if len(poles) != 4:
            msg = f"recovery_poles needs 4 values (rad/s, as -p), got {len(poles)}"
            raise ParameterError(msg)
        self.recovery_samples = max(3, round(finite_positive("recovery_time", recovery_time, " s") / self.Ts))
        # prod (s + p_i) = s^4 + c3 s^3 + c2 s^2 + c1 s + c0, as a last row (minus the model's: _use)
        row = -np.poly(-np.array(poles))[:0:-1]
        self._recovery_last_row = row
        # The error the recovery makes decay, predicted (e_dot = A_r e, exactly per sample):
        # z_m + e_pred is the trajectory the loop is made to follow, from the joint's state
        # to the model at rest; it is what the step reports as z_m while recovering.
        A_r = np.diag(np.ones(3), 1)
        A_r[3] = row
        self._recovery_step = expm(A_r * self.Ts)
        self._e_pred = np.zeros(4)
        self.recovering = 0  # samples of recovery left
        self.zeta: FloatArray | float = 0.0
        self.integral: FloatArray | float = 0.0
        self._last_sigma: FloatArray | float = 0.0
        self._last_u_n: FloatArray | float = 0.0
        self.set_gains(gains)
        self._use(reference)
        self.reset(np.zeros(4) if batch is None else np.zeros((batch, 4)))

    def _use(self, reference: ReferenceModel) -> None:
        """The terms that depend on the reference model."""
        plant = self.plant
        self.reference = reference
        self.L = (np.asarray(plant.a) - np.asarray(reference.am)) / plant.b4
        self.M = reference.bm4 / plant.b4
        # zeta_dot = -b'A_m z - b'B_m u_m = -b4 (am . z) - b4 bm4 u_m
        self._zeta_z = -plant.b4 * np.asarray(reference.am)
        self._zeta_u = -plant.b4 * reference.bm4
        self._recovery_row = self._recovery_last_row - np.asarray(reference.am)
        self._Adm, self._Bdm = discretize_zoh(reference.A, reference.B, self.Ts)
        self._AdmT = np.ascontiguousarray(self._Adm.T)

    def set_reference(self, reference: ReferenceModel) -> None:
        """Follow ``reference`` from the next step on. The model's state z_m, zeta and the integral
        of sigma are carried over: y_m and its derivatives go on from where they are (no jump),
        sigma is unchanged, and from there the new model's dynamics take over. The step this makes
        in u (L and M change) is the caller's to fade (``ControllerRuntime``)."""
        self._use(reference)

    @property
    def gains(self) -> Gains | tuple[Gains, ...]:
        return self._gains

    @property
    def law(self) -> str:
        """Its name as the ``law`` parameter says it."""
        return "ude_smc" if self.use_ude else "smc" if self.switching is None else "smc_bl"

    @property
    def terms(self) -> LawTerms:
        return LawTerms(
            b4=self._b4,
            inv_btb=self._inv_btb,
            L=self.L,
            M=self.M,
            zeta_z=self._zeta_z,
            zeta_u=self._zeta_u,
            k=self._k,
            inv_tau=self._inv_tau,
            use_ude=self.use_ude,
            voltage_limit=self.voltage_limit,
            anti_windup=self.anti_windup,
            switching=self.switching,
            reference_step=(self._Adm, self._Bdm),
        )

    @property
    def last_sigma(self) -> FloatArray | float:
        """The sliding variable of the last step: what a bumpless gain change holds."""
        return self._last_sigma

    def _check(self, gains: Gains | Sequence[Gains]) -> tuple[tuple[Gains, ...], float]:
        if isinstance(gains, Gains):
            seq: tuple[Gains, ...] = (gains,)
        else:
            seq = tuple(gains)
            if self.batch is None or len(seq) != self.batch:
                msg = f"got {len(seq)} gain sets for a batch of {self.batch}"
                raise ParameterError(msg)
        ts = {g.sample_time for g in seq}
        if len(ts) != 1 or None in ts:
            msg = f"every Gains needs the same sample_time, got {sorted(map(str, ts))}"
            raise ParameterError(msg)
        new_ts = ts.pop()
        assert new_ts is not None
        return seq, new_ts

    def set_gains(self, gains: Gains | Sequence[Gains], *, bumpless: bool = True) -> None:
        """Apply new gains from the next step on (see the module doc).

        With ``bumpless`` the integral of sigma is re-initialised so that the
        gain-dependent part of the voltage, ``-(k sigma + (sigma + k I)/tau)/b'b``,
        is the same before and after the change for the last sigma.
        """
        seq, new_ts = self._check(gains)
        if new_ts != self.Ts:
            msg = f"sample_time cannot change at run time ({self.Ts} s -> {new_ts} s)"
            raise ParameterError(msg)
        old = (self._k, self._inv_tau) if hasattr(self, "_k") else None
        self._set(gains, seq)
        if bumpless and old is not None and self.use_ude:
            self.integral = bumpless_integral(*old, self._k, self._inv_tau, self._last_sigma, self.integral)

    def _set(self, gains: Gains | Sequence[Gains], seq: tuple[Gains, ...]) -> None:
        self._gains = gains if isinstance(gains, Gains) else seq
        if len(seq) == 1:
            self._k: FloatArray | float = seq[0].k
            self._inv_tau: FloatArray | float = 1.0 / seq[0].tau
        else:
            self._k = np.array([g.k for g in seq])
            self._inv_tau = 1.0 / np.array([g.tau for g in seq])

    def reset(
        self,
        z0: ArrayLike,
        z_m0: ArrayLike | None = None,
        *,
        keep_estimate: bool = False,
        recover: float | None = None,
    ) -> None:
        """Start at plant state ``z0``: ``zeta = -b'z0`` (so sigma = 0), integral 0.

        The reference model starts at ``z_m0``, by default at ``z0`` (zero initial
        tracking error, as in the paper where both are 0). With ``keep_estimate``
        the integral is set so that the UDE's estimate of the disturbance is the
        last one it made, not 0: after a gap the loop resumes knowing what it knew.
        ``recover`` (after a gap; one loop) is the command u_m at the resume: the model
        starts at rest (module doc) and the error to it decays with the recovery poles.
        """
        if recover is not None:
            if self.batch is not None:
                msg = "a recovery is for one loop (the nodes'), not a batch"
                raise ParameterError(msg)
            dc = self.reference.dc_gain
            rest = dc * float(recover) if math.isfinite(dc) else float(np.asarray(z0)[0])
            z_m0 = np.array([rest, 0.0, 0.0, 0.0])
            self._e_pred = np.asarray(z0, dtype=np.float64) - z_m0
        self.recovering = 0 if recover is None else self.recovery_samples
        last_u_n = self._last_u_n
        z0 = np.array(z0, dtype=np.float64)
        shape = (4,) if self.batch is None else (self.batch, 4)
        if z0.shape != shape:
            z0 = np.broadcast_to(z0, shape).copy()
        zeta = -self._b4 * z0[..., 3]
        self.zeta = zeta if self.batch is not None else float(zeta)
        self.integral = np.zeros(z0.shape[:-1]) if self.batch is not None else 0.0
        self.z_m = z0.copy() if z_m0 is None else np.broadcast_to(np.asarray(z_m0, float), shape).copy()
        # sigma at the last step (0 at the start): what a bumpless gain change holds
        self._last_sigma = np.zeros(z0.shape[:-1]) if self.batch is not None else 0.0
        if keep_estimate and self.use_ude:
            # u_n = -(sigma + k I) / (tau b'b) with sigma = 0
            self.integral = -last_u_n / (self._inv_tau * self._inv_btb) / self._k
        self._last_u_n = last_u_n if keep_estimate else 0.0 * self._last_sigma

    def set_estimate(self, e_hat: float | FloatArray) -> None:
        """The disturbance estimate a ``reset(..., keep_estimate=True)`` starts from."""
        self._last_u_n = -np.asarray(e_hat, dtype=np.float64) if self.batch is not None else -float(e_hat)

    def step(self, z: ArrayLike, u_m: float | FloatArray) -> ControlStep:
        """One control step: the voltage for measured ``z`` and command ``u_m``."""
        z = np.asarray(z, dtype=np.float64)
        z3 = z[..., 3]
        sigma = self._b4 * z3 + self.zeta
        Lz: Any = rows_times(z, self.L)  # a number for one loop, an array for a batch
        k, inv_tau = self._k, self._inv_tau
        u_eq, u_n = ude_voltage(Lz, u_m, sigma, self.integral, self.M, k, inv_tau, self._inv_btb, self.use_ude)
        if self.switching is not None:
            u_n = switching_voltage(sigma, self._inv_btb, *self.switching)
        recovery, z_m = 0.0, self.z_m
        if self.recovering:
            # w = 1, then down to 0 over the last third (the module doc)
            w = min(1.0, 3.0 * self.recovering / self.recovery_samples)
            recovery = w * float(self._recovery_row @ (z - self.z_m))
            u_eq = u_eq + recovery / self._b4
            self.recovering -= 1
            z_m = self.z_m + self._e_pred
            self._e_pred = self._recovery_step @ self._e_pred
        u_raw = u_eq + u_n
        lim = self.voltage_limit
        if lim is None:
            u = u_raw
        elif self.batch is None:
            u = min(max(u_raw, -lim), lim)
        else:
            u = np.clip(u_raw, -lim, lim)
        zeta_dot = rows_times(z, self._zeta_z) + self._zeta_u * u_m - self._b4 * recovery
        zeta_dot, int_dot = integrator_rates(self.anti_windup, zeta_dot, sigma, u_raw, u, self._inv_btb)
        out = ControlStep(u, sigma, -u_n, u_eq, u_n, z_m, u_raw)
        self._last_sigma, self._last_u_n = sigma, u_n
        # Advance the states to the next sample.
        self.zeta = self.zeta + self.Ts * zeta_dot
        self.integral = self.integral + self.Ts * int_dot
        self.z_m = rows_times(self.z_m, self._AdmT) + np.multiply.outer(u_m, self._Bdm)
        return out
