"""The Quanser rotary flexible joint: parameters, state spaces, coordinates.

Two coordinate systems are used throughout:

* the physical state ``s = [theta, alpha, theta_dot, alpha_dot]`` (servo angle,
  arm deflection, both read by encoders; radians and rad/s), eq. 27-31 of the
  paper, with the motor voltage ``Vm`` as input;
* the phase variables ``z = [y, y_dot, y_ddot, y_dddot]`` of the tip angle
  ``y = theta + alpha``, in which the plant is in companion form
  ``z_dot = A z + B (u + e)`` with ``B = [0, 0, 0, b4]`` (eq. 38).

Nothing here imports ROS. Arrays are float64 numpy arrays; functions that take a
state accept one state of shape ``(4,)`` or a batch of shape ``(N, 4)``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, fields, replace

import numpy as np
from numpy.typing import ArrayLike, NDArray

from flexjoint_ros.core.validate import finite_positive
from flexjoint_ros.errors import ParameterError

FloatArray = NDArray[np.float64]

__all__ = [
    "COURSEWARE_REFERENCE",
    "COURSEWARE_RIG",
    "FASTEST_REFERENCE_POLE_TS",
    "PAPER_PLANT",
    "PAPER_REFERENCE",
    "PAPER_RIG",
    "REFERENCE_PRESETS",
    "RIGS",
    "UNIT_DC_REFERENCE",
    "PhaseModel",
    "QuanserParams",
    "ReferenceModel",
    "check_reference_sampling",
    "from_phase",
    "phase_matrices",
    "phase_model",
    "phase_transform",
    "physical_matrices",
    "physical_state_space",
    "pole_spec",
    "reference_preset",
    "rig_preset",
    "to_phase",
    "unit_dc_reference",
]


@dataclass(frozen=True)
class QuanserParams:
    """Physical parameters of the Quanser SRV02 + rotary flexible joint (paper, Sec. III).

    Units: N*m/rad, kg*m^2, ohm, N*m/A, V*s/rad, N*m*s/rad.

    ``Barm`` is the link's own viscous damping, between the hub and the arm (a torque
    ``-Barm alpha_dot`` on the arm, its reaction on the servo). The paper has none, nor has
    Quanser's ``config_rotflex.m`` (``Barm = 0``); real links have some, so it can be set
    (and drawn in a Monte Carlo), while the controllers' model keeps none.
    """

    Ks: float = 1.248  # joint stiffness
    eta_m: float = 0.69  # motor efficiency
    eta_g: float = 0.9  # gearbox efficiency
    Kt: float = 0.00767  # motor torque constant
    Km: float = 0.00767  # back-EMF constant
    Kg: float = 70.0  # total gear ratio (high gear)
    Jeq: float = 0.00258  # equivalent servo inertia at the load
    Jarm: float = 0.00352  # arm inertia
    Rm: float = 2.6  # armature resistance
    # The paper does not give Beq. 0.004 reproduces its printed a44 = -28;
    # Quanser's SRV02 file gives 0.015 (high gear), which makes a44 about -32.5.
    Beq: float = 0.004
    Barm: float = 0.0  # the link's own viscous damping (none in the paper and in config_rotflex.m)

    def __post_init__(self) -> None:
        for f in fields(self):
            if f.name == "Barm":
                if isinstance(self.Barm, bool) or not isinstance(self.Barm, (int, float)):
                    msg = f"Barm must be a number, got {self.Barm!r}"
                    raise ParameterError(msg)
                if not (math.isfinite(self.Barm) and self.Barm >= 0.0):
                    msg = f"Barm (the link's damping) must be finite and >= 0 N*m*s/rad, got {self.Barm!r}"
                    raise ParameterError(msg)
                continue
            finite_positive(f.name, getattr(self, f.name))
        for name in ("eta_m", "eta_g"):
            if getattr(self, name) > 1.0:
                msg = f"{name} is an efficiency and must be <= 1, got {getattr(self, name)!r}"
                raise ParameterError(msg)

    @property
    def F1(self) -> float:
        """Viscous + back-EMF damping of the servo, 1/s (eq. 27)."""
        return (self.eta_m * self.eta_g * self.Kt * self.Km * self.Kg**2 + self.Beq * self.Rm) / (self.Jeq * self.Rm)

    @property
    def F2(self) -> float:
        """Voltage-to-acceleration gain, rad/s^2/V (eq. 27; the paper prints Km for Kg)."""
        return self.eta_m * self.eta_g * self.Kt * self.Kg / (self.Jeq * self.Rm)

    def scaled(self, **factors: float) -> QuanserParams:
        """A copy with some parameters multiplied, e.g. ``scaled(Ks=1.2)``."""
        names = {f.name for f in fields(self)}
        unknown = sorted(set(factors) - names)
        if unknown:
            msg = f"unknown Quanser parameter(s) {unknown}; known: {sorted(names)}"
            raise ParameterError(msg)
        return replace(self, **{n: getattr(self, n) * float(v) for n, v in factors.items()})


def physical_state_space(p: QuanserParams) -> tuple[FloatArray, FloatArray]:
    """``(A, B)`` of eq. 27 in ``s = [theta, alpha, theta_dot, alpha_dot]``, input Vm.

    With the link's damping: ``Jarm (theta_ddot + alpha_ddot) = -Ks alpha - Barm alpha_dot`` on
    the arm and ``+Barm alpha_dot / Jeq`` on the servo, as the spring's torque enters both.
    """
    a_theta = p.Ks / p.Jeq
    a_alpha = -p.Ks * (p.Jeq + p.Jarm) / (p.Jeq * p.Jarm)
    d_theta = p.Barm / p.Jeq
    d_alpha = -p.Barm * (p.Jeq + p.Jarm) / (p.Jeq * p.Jarm)
    A = np.array(
        [
            [0.0, 0.0, 1.0, 0.0],
            [0.0, 0.0, 0.0, 1.0],
            [0.0, a_theta, -p.F1, d_theta],
            [0.0, a_alpha, p.F1, d_alpha],
        ]
    )
    B = np.array([0.0, 0.0, p.F2, -p.F2])
    return A, B


def phase_transform(p: QuanserParams) -> FloatArray:
    """``T`` with ``z = T s``: z1 = theta+alpha, z2 = its rate, z3 = -(Ks/Jarm) alpha, z4 = its rate.

    Without the link's damping z3 and z4 are the tip's acceleration and jerk. With it they are
    not (the tip's acceleration is ``-(Ks alpha + Barm alpha_dot)/Jarm``), but ``T`` is the same
    exact change of coordinates: :func:`phase_matrices` gives the plant in it."""
    c = -p.Ks / p.Jarm
    return np.array(
        [
            [1.0, 1.0, 0.0, 0.0],
            [0.0, 0.0, 1.0, 1.0],
            [0.0, c, 0.0, 0.0],
            [0.0, 0.0, 0.0, c],
        ]
    )


def _states(x: ArrayLike, name: str) -> FloatArray:
    arr = np.asarray(x, dtype=np.float64)
    if arr.shape[-1:] != (4,) or arr.ndim > 2:
        msg = f"{name} must have shape (4,) or (N, 4), got {arr.shape}"
        raise ParameterError(msg)
    return arr


def to_phase(s: ArrayLike, p: QuanserParams) -> FloatArray:
    """Physical state(s) to phase variables."""
    return _states(s, "s") @ phase_transform(p).T


def from_phase(z: ArrayLike, p: QuanserParams) -> FloatArray:
    """Phase variables back to physical state(s)."""
    return _states(z, "z") @ np.linalg.inv(phase_transform(p)).T


def _row4(owner: str, field: str, row: object) -> tuple[float, float, float, float]:
    """A companion form's last row: four finite numbers."""
    vals = tuple(float(v) for v in row)  # type: ignore[attr-defined]
    if len(vals) != 4 or not all(math.isfinite(v) for v in vals):
        msg = f"{owner}.{field} must be 4 finite numbers, got {row!r}"
        raise ParameterError(msg)
    return vals


class _CompanionForm:
    """``x_dot = A x + B u`` with A in companion form: ones above the diagonal,
    the last row given, and B = [0, 0, 0, gain] (the plant and the reference model)."""

    def _last_row(self) -> tuple[float, float, float, float]:
        raise NotImplementedError

    def _gain(self) -> float:
        raise NotImplementedError

    @property
    def A(self) -> FloatArray:
        A = np.eye(4, k=1)
        A[3, :] = self._last_row()
        return A

    @property
    def B(self) -> FloatArray:
        return np.array([0.0, 0.0, 0.0, self._gain()])


@dataclass(frozen=True)
class PhaseModel(_CompanionForm):
    """A plant in companion form: last row ``a`` of A and input gain ``b4``."""

    a: tuple[float, float, float, float]
    b4: float
    name: str = "custom"

    def __post_init__(self) -> None:
        object.__setattr__(self, "a", _row4("PhaseModel", "a", self.a))
        if not math.isfinite(self.b4) or self.b4 == 0.0:
            msg = f"PhaseModel.b4 must be finite and non-zero, got {self.b4!r}"
            raise ParameterError(msg)

    def _last_row(self) -> tuple[float, float, float, float]:
        return self.a

    def _gain(self) -> float:
        return self.b4

    def perturbed(self, uncertainty: float) -> PhaseModel:
        """The paper's uncertainty: last row of A and b4 scaled by ``1 + uncertainty``."""
        if not math.isfinite(uncertainty) or uncertainty <= -1.0:
            msg = f"uncertainty must be finite and > -1, got {uncertainty!r}"
            raise ParameterError(msg)
        s = 1.0 + uncertainty
        return PhaseModel(
            tuple(s * v for v in self.a),  # type: ignore[arg-type]
            s * self.b4,
            f"{self.name}{uncertainty:+.0%}",
        )


def phase_model(p: QuanserParams) -> PhaseModel:
    """The Quanser plant in phase variables, derived from the parameters, without the link's
    damping (the controllers' model: the paper's; :func:`phase_matrices` has it).

    ``a = [0, -Ks F1/Jarm, -Ks (Jeq+Jarm)/(Jeq Jarm), -F1]``, ``b4 = Ks F2 / Jarm``.
    """
    a42 = -p.Ks * p.F1 / p.Jarm
    a43 = -p.Ks * (p.Jeq + p.Jarm) / (p.Jeq * p.Jarm)
    return PhaseModel((0.0, a42, a43, -p.F1), p.Ks * p.F2 / p.Jarm, "quanser")


def phase_matrices(p: QuanserParams, uncertainty: float = 0.0) -> tuple[FloatArray, FloatArray]:
    """``(A_z, B_z)`` of the plant in ``z = T s`` (:func:`phase_transform`), perturbed as in the
    paper (the last row of A and b4 scaled by ``1 + uncertainty``).

    Without the link's damping this is the companion form of :func:`phase_model`. With it,
    ``z2_dot = z3 + (Barm/Ks) z4`` and the last row gains ``-Barm (Jeq+Jarm)/(Jeq Jarm)`` on z4
    (from ``alpha_ddot``'s damping term, times ``-Ks/Jarm``); ``B_z`` is unchanged, since the
    voltage does not act on the arm's own balance ``Jarm y_ddot = -Ks alpha - Barm alpha_dot``.
    """
    base = phase_model(p)
    last = np.asarray(base.a, dtype=np.float64).copy()
    A = np.eye(4, k=1)
    if p.Barm:
        A[1, 3] = p.Barm / p.Ks
        last[3] -= p.Barm * (p.Jeq + p.Jarm) / (p.Jeq * p.Jarm)
    pm = PhaseModel(tuple(last), base.b4, base.name).perturbed(uncertainty)  # type: ignore[arg-type]
    A[3, :] = pm.a
    return A, pm.B


#: The paper's numeric plant (eq. 38). Its b4 = 10007 repeats a42; the
#: parameters give about 17 622 (see the README, known differences).
PAPER_PLANT = PhaseModel((0.0, -10007.0, -837.0, -28.0), 10007.0, "paper")


@dataclass(frozen=True)
class ReferenceModel(_CompanionForm):
    """``z_m_dot = A_m z_m + B_m u_m`` in companion form (last row ``am``, gain ``bm4``)."""

    am: tuple[float, float, float, float]
    bm4: float
    name: str = "custom"

    def __post_init__(self) -> None:
        object.__setattr__(self, "am", _row4("ReferenceModel", "am", self.am))
        if not math.isfinite(self.bm4):
            msg = f"ReferenceModel.bm4 must be finite, got {self.bm4!r}"
            raise ParameterError(msg)
        if np.any(np.linalg.eigvals(self.A).real > 1e-12):
            msg = f"reference model {self.name!r} has an unstable pole: {np.linalg.eigvals(self.A)}"
            raise ParameterError(msg)

    def _last_row(self) -> tuple[float, float, float, float]:
        return self.am

    def _gain(self) -> float:
        return self.bm4

    @property
    def dc_gain(self) -> float:
        """Steady tip angle per unit u_m; infinite when the model has a pole at 0."""
        return math.inf if self.am[0] == 0.0 else -self.bm4 / self.am[0]


#: The paper's reference model (eq. 39). A_m has a pole at 0, so a constant u_m
#: makes the model's tip angle ramp: u_m acts as a tip-rate command.
PAPER_REFERENCE = ReferenceModel((0.0, -560.0, -320.0, -85.0), 160.0, "paper")

#: Unit DC gain: u_m is a tip-angle set-point. Poles: the paper's three
#: (-81.1 and -1.93 +/- 1.78j) with its pole at 0 moved to -2 rad/s, so the
#: transient stays the paper's and the angle settles (within 2 % of a step after 2.29 s) instead
#: of ramping. (s + 2)(s^3 + 85 s^2 + 320 s + 560) = s^4 + 87 s^3 + 490 s^2 + 1200 s + 1120.
UNIT_DC_REFERENCE = ReferenceModel((-1120.0, -1200.0, -490.0, -87.0), 1120.0, "unit_dc")


def pole_spec(spec: Sequence[float], *, name: str = "poles", complex_pair: bool = False) -> tuple[complex, ...]:
    """``[wn, zeta, p3, p4]`` (the courseware's way of saying four poles) to the poles: the pair
    ``-zeta wn +/- j wn sqrt(1 - zeta^2)`` and ``-p3``, ``-p4``; ``zeta`` in (0, 1], or in (0, 1)
    with ``complex_pair`` (a pole placement needs distinct poles). ``name`` heads the errors."""
    vals = list(spec)
    if len(vals) != 4:
        msg = f"{name}: need [wn, zeta, p3, p4], got {vals!r}"
        raise ParameterError(msg)
    try:
        wn, zeta, p3, p4 = (float(v) for v in vals)
    except (TypeError, ValueError):
        msg = f"{name}: need 4 numbers [wn, zeta, p3, p4], got {vals!r}"
        raise ParameterError(msg) from None
    for what, v in (("wn", wn), ("p3", p3), ("p4", p4)):
        try:
            finite_positive(f"{name}: {what}", v, " rad/s")
        except ParameterError as exc:
            why = f": the pole at {-v:g} rad/s would not be in the left half-plane (unstable)" if v <= 0.0 else ""
            raise ParameterError(f"{exc}{why}") from None
    top = zeta < 1.0 if complex_pair else zeta <= 1.0
    if not (math.isfinite(zeta) and zeta > 0.0 and top):
        msg = f"{name}: zeta={zeta!r} must be in (0, {'1)' if complex_pair else '1]'}" + (
            ": the dominant pair is complex" if complex_pair else ": 0 is undamped, above 1 not a pair"
        )
        raise ParameterError(msg)
    re, im = -zeta * wn, wn * math.sqrt(max(0.0, 1.0 - zeta * zeta))
    return (complex(re, im), complex(re, -im), complex(-p3), complex(-p4))


def unit_dc_reference(spec: Sequence[float], name: str = "poles") -> ReferenceModel:
    """The unit-DC reference model (u_m a tip-angle set-point) with the poles ``[wn, zeta, p3, p4]``
    (:func:`pole_spec`): ``prod (s - p_i) = s^4 + c1 s^3 + c2 s^2 + c3 s + c4``, so
    ``am = [-c4, -c3, -c2, -c1]`` and ``bm4 = c4``."""
    c = np.real(np.poly(pole_spec(spec, name="reference_poles")))
    return ReferenceModel((-c[4], -c[3], -c[2], -c[1]), float(c[4]), name)


#: Sampled at Ts, the loop follows a model whose fastest pole is at most this over Ts: the
#: model's own transient then spans at least five samples (the fastest preset, the paper's -81.1
#: rad/s, is 0.081/Ts at 1 kHz), well inside the velocity filter's 628 rad/s.
FASTEST_REFERENCE_POLE_TS = 0.2


def check_reference_sampling(reference: ReferenceModel, sample_time: float) -> None:
    """ParameterError if the sampled loop cannot follow ``reference`` at ``sample_time``."""
    fastest = float(np.max(np.abs(np.linalg.eigvals(reference.A))))
    if fastest * sample_time > FASTEST_REFERENCE_POLE_TS:
        msg = (
            f"reference model {reference.name!r}: its fastest pole, {fastest:.4g} rad/s, is too fast for the "
            f"sample time Ts={sample_time:g} s (at most {FASTEST_REFERENCE_POLE_TS:g}/Ts = "
            f"{FASTEST_REFERENCE_POLE_TS / sample_time:g} rad/s): the sampled loop cannot follow it"
        )
        raise ParameterError(msg)


#: The state feedback's default closed loop as a reference model: wn = 20 rad/s, zeta = 0.6,
#: -30, -40 rad/s (the Quanser courseware's poles, core/statefeedback.py), unit DC gain.
COURSEWARE_REFERENCE = unit_dc_reference((20.0, 0.6, 30.0, 40.0), "courseware")

#: The reference models by name (the ``reference_model`` parameter's presets).
REFERENCE_PRESETS: dict[str, ReferenceModel] = {
    "paper": PAPER_REFERENCE,
    "unit_dc": UNIT_DC_REFERENCE,
    "courseware": COURSEWARE_REFERENCE,
}


def reference_preset(name: str) -> ReferenceModel:
    """A reference model by name: ``paper``, ``unit_dc`` or ``courseware``."""
    try:
        return REFERENCE_PRESETS[name]
    except KeyError:
        msg = f"unknown reference model {name!r}; choose one of {sorted(REFERENCE_PRESETS)}"
        raise ParameterError(msg) from None


#: The paper's parameters (Sec. III; Beq chosen to reproduce its printed a44).
PAPER_RIG = QuanserParams()

#: The rotflex as Quanser's 2010 courseware configures it: ``setup_srv02_exp05_rotflex.m`` (SRV02
#: high gear, the tachometer option, the ROTFLEX load), ``config_srv02.m`` (Rm 2.6 ohm, kt = km =
#: 7.68e-3, Kg 70, eta_g 0.9, eta_m 0.69; Jeq = Kg^2 Jm eta_g + Jl = 2.584e-3 kg m^2 with that
#: load), ``config_rotflex.m`` (spring 2 at hub B, arm position 2: Ks = 1.2485 N m/rad; the 64 g,
#: 11.75 in main arm alone: Jarm = m L^2 / 3 = 1.90e-3 kg m^2; Barm = 0) and Beq = 0.0015 N m s/rad,
#: the value of the copy whose author marks Quanser's 4e-3 as wrong.
COURSEWARE_RIG = QuanserParams(
    Ks=1.2485, Kt=0.00768, Km=0.00768, Jeq=0.002584, Jarm=0.064 * (11.75 * 0.0254) ** 2 / 3.0, Beq=0.0015
)

RIGS: dict[str, QuanserParams] = {"paper": PAPER_RIG, "courseware": COURSEWARE_RIG}


def rig_preset(name: str) -> QuanserParams:
    """The rig's parameters by name: ``paper`` or ``courseware``."""
    try:
        return RIGS[name]
    except KeyError:
        msg = f"unknown rig {name!r}; choose one of {sorted(RIGS)}"
        raise ParameterError(msg) from None


def physical_matrices(params: QuanserParams, uncertainty: float | FloatArray) -> tuple[FloatArray, FloatArray]:
    """Physical (A, B) of the Quanser plant perturbed as in the paper.

    The perturbation is defined in phase variables and mapped back with ``T``:
    ``A_s = T^-1 A_z T``, ``B_s = T^-1 B_z``. With no perturbation this equals
    :func:`physical_state_space` exactly (eq. 31 in z).
    """
    T = phase_transform(params)
    Ti = np.linalg.inv(T)
    unc = np.atleast_1d(np.asarray(uncertainty, dtype=np.float64))
    As, Bs = [], []
    for d in unc:
        Az, Bz = phase_matrices(params, float(d))
        As.append(Ti @ Az @ T)
        Bs.append(Ti @ Bz)
    if np.ndim(uncertainty) == 0:
        return As[0], Bs[0]
    return np.array(As), np.array(Bs)
