"""The sampled closed loop the ROS nodes run, offline, for one scenario or a batch of N.

The plant advanced exactly per sample (:mod:`flexjoint_ros.core.plant`), the encoders quantised,
velocities from the filtered derivative (physical plant), the discrete
controller (:mod:`flexjoint_ros.core.controller`) with its voltage limit at the same sample time.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from flexjoint_ros.core.command import Command
from flexjoint_ros.core.controller import Gains, UdeSlidingModeController
from flexjoint_ros.core.filters import DEFAULT_CUTOFFS_HZ, PhaseEstimator
from flexjoint_ros.core.linalg import rows_times
from flexjoint_ros.core.model import PhaseModel, QuanserParams, ReferenceModel, phase_model, physical_matrices
from flexjoint_ros.core.plant import Disturbance, PlantSimulator
from flexjoint_ros.core.scalar import run_scalar
from flexjoint_ros.core.statefeedback import StateFeedbackController
from flexjoint_ros.errors import ParameterError

FloatArray = NDArray[np.float64]

__all__ = [
    "FOLLOW_MAX_VOLTS",
    "FOLLOW_STEP_RAD",
    "LAWS",
    "SAMPLED_LAWS",
    "RigVariations",
    "SampledResult",
    "SampledScenario",
    "check_followable",
    "simulate_sampled",
]

LAWS = ("ude_smc", "smc", "state_feedback")
#: The offline loop's laws: the nodes' three, and two baselines for a comparison: ``smc_bl``, the
#: classical sliding mode (the equivalent control and a boundary-layer switching term, ``switching``),
#: and ``state_feedback_i``, state feedback with integral action on the tip error (``integral_feedback``).
SAMPLED_LAWS = (*LAWS, "smc_bl", "state_feedback_i")


# --------------------------------------------------------------------------- sampled


@dataclass(frozen=True)
class RigVariations:
    """How each run's true rig differs, one value per run of a batch (a Monte Carlo's draws).

    ``params`` are the true physical parameters (the controller keeps its
    nominal model); the disturbance may carry one amplitude and frequency per
    run; ``delay_steps`` are whole samples between a measurement and its
    command reaching the plant; ``encoder_offset`` (rad, shape ``(N, 2)``) is
    added to the theta and alpha readings (a homing error); the amplifier
    multiplies the command by ``amplifier_gain`` before its limit.
    """

    params: tuple[QuanserParams, ...]
    disturbance: Disturbance
    delay_steps: NDArray[np.int64]
    encoder_offset: FloatArray
    amplifier_gain: FloatArray

    def __post_init__(self) -> None:
        n = len(self.params)
        sizes = {
            "disturbance amplitude": np.size(self.disturbance.amplitude),
            "disturbance frequency": np.size(self.disturbance.frequency_hz),
            "delay_steps": len(self.delay_steps),
            "encoder_offset": len(self.encoder_offset),
            "amplifier_gain": len(self.amplifier_gain),
        }
        wrong = {k: v for k, v in sizes.items() if v not in (1, n)}
        if wrong or n == 0:
            msg = f"rig variations need one value per run ({n} params sets), got {wrong or 'none'}"
            raise ParameterError(msg)
        if np.shape(self.encoder_offset)[-1:] != (2,):
            msg = f"encoder_offset is (N, 2) rad (theta, alpha), got shape {np.shape(self.encoder_offset)}"
            raise ParameterError(msg)
        delays = np.asarray(self.delay_steps)
        if delays.dtype.kind not in "iu" or np.any(delays < 0):
            msg = f"delay_steps must be whole samples >= 0, got {self.delay_steps!r}"
            raise ParameterError(msg)
        gain = np.asarray(self.amplifier_gain, dtype=np.float64)
        if not np.all(np.isfinite(gain)) or np.any(gain <= 0.0):
            msg = f"amplifier_gain must be finite and > 0, got {self.amplifier_gain!r}"
            raise ParameterError(msg)

    def __len__(self) -> int:
        return len(self.params)


@dataclass(frozen=True)
class SampledScenario:
    """A sampled closed-loop run (or a batch of them).

    The true plant is either the physical Quanser model (``true_params``; the
    encoders read theta and alpha, velocities come from the filtered derivative)
    or a phase-variable model (``true_phase``; the full state z is measured, as
    the paper assumes). ``uncertainty`` scales the true plant's phase-variable
    last row and b4 (the paper's perturbation); lists give one value per run.
    """

    nominal: PhaseModel
    reference: ReferenceModel
    gains: Gains | Sequence[Gains]
    duration: float = 10.0
    true_params: QuanserParams | None = None
    true_phase: PhaseModel | None = None
    uncertainty: float | Sequence[float] = 0.0
    disturbance: Disturbance = field(default_factory=Disturbance)
    voltage_limit: float | None = 10.0
    counts_per_rev: int | None = 4096
    cutoffs_hz: tuple[float, float] = DEFAULT_CUTOFFS_HZ
    nominal_params: QuanserParams = field(default_factory=QuanserParams)
    filter_damping: float = 0.9
    #: Samples between a measurement and the command computed from it reaching
    #: the plant: 0 (lockstep, offline) or 1 (free-running nodes apply the
    #: latest command at the plant's next tick).
    delay_steps: int = 0
    #: Gain changes during the run: (time in s, new gains), applied from the
    #: first sample at or after that time (one loop only).
    gain_changes: tuple[tuple[float, Gains], ...] = ()
    #: Initial physical state (physical plant) or z (phase-variable plant).
    x0: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    command: Command = field(default_factory=Command)
    use_ude: bool = True
    #: The controller knows the amplifier's ``voltage_limit`` and clips to it
    #: (False: the unlimited law of the paper, the plant still saturates).
    limited_controller: bool = True
    anti_windup: str = "back_calculation"
    #: ``ude_smc`` (the paper's law), ``smc`` (the same without the UDE) or ``state_feedback``
    #: (the courseware's full-state feedback, core/statefeedback.py; physical plant only)
    law: str = "ude_smc"
    #: state_feedback: K on [theta, alpha, theta_dot, alpha_dot]; None: the courseware's poles
    feedback_gain: tuple[float, float, float, float] | None = None
    #: state_feedback_i: (K, Ki) of u = K (x_d - s) + Ki xi (statefeedback.place_integral_gain)
    integral_feedback: tuple[tuple[float, float, float, float], float] | None = None
    #: smc_bl: (eta V, phi V s) of the boundary-layer switching term (controller.switching_voltage)
    switching: tuple[float, float] = (4.0, 0.04)
    #: Per-run differences of the true rig (a batch only; physical plant). They
    #: replace ``true_params``, ``disturbance`` and ``delay_steps`` run by run.
    variations: RigVariations | None = None

    def __post_init__(self) -> None:
        if self.law not in SAMPLED_LAWS:
            msg = f"law={self.law!r} is not one of {list(SAMPLED_LAWS)}"
            raise ParameterError(msg)
        if self.law == "state_feedback_i" and self.integral_feedback is None:
            msg = "law='state_feedback_i' needs integral_feedback: (K, Ki), e.g. from place_integral_gain"
            raise ParameterError(msg)
        if self.law.startswith("state_feedback") and self.true_params is None:
            msg = "law='state_feedback' is designed on the physical model: give true_params (the Quanser plant)"
            raise ParameterError(msg)
        if self.law.startswith("state_feedback") and self.gain_changes:
            msg = "gain_changes change k and tau: law='state_feedback' has neither"
            raise ParameterError(msg)
        if self.variations is not None and self.true_params is None:
            msg = "variations are of the physical rig: give true_params (the Quanser plant)"
            raise ParameterError(msg)
        if not math.isfinite(self.duration) or self.duration < self.sample_time:
            msg = f"duration must be finite and at least one sample ({self.sample_time} s), got {self.duration!r}"
            raise ParameterError(msg)

    @property
    def sample_time(self) -> float:
        g = self.gains if isinstance(self.gains, Gains) else self.gains[0]
        assert g.sample_time is not None
        return g.sample_time

    @property
    def steps(self) -> int:
        return round(self.duration / self.sample_time)

    @property
    def batch(self) -> int | None:
        sizes = set()
        if not isinstance(self.gains, Gains):
            sizes.add(len(self.gains))
        if not isinstance(self.uncertainty, (int, float)):
            sizes.add(len(self.uncertainty))
        if self.variations is not None:
            sizes.add(len(self.variations))
        if len(sizes) > 1:
            msg = f"gains and uncertainty lists differ in length: {sorted(sizes)}"
            raise ParameterError(msg)
        return sizes.pop() if sizes else None


@dataclass
class SampledResult:
    """Metrics per run (arrays of shape ``(N,)``, or floats for one run); with
    ``record=True`` also the trajectories, shape ``(steps,)`` or ``(steps, N)``."""

    sample_time: float
    rms_tracking_error: FloatArray
    max_abs_tracking_error: FloatArray
    max_abs_sigma: FloatArray
    max_abs_voltage: FloatArray
    time_at_limit: FloatArray
    #: max abs(e) over the run's last second (all of it when shorter): a run that settles has it small
    final_max_abs_tracking_error: FloatArray
    trajectories: dict[str, FloatArray] = field(default_factory=dict)


def simulate_sampled(
    scenario: SampledScenario,
    *,
    record: bool | str = False,
) -> SampledResult:
    """Run the sampled loop; the tracking error is the true tip angle minus y_m. ``record``: the
    trajectories too; ``"tip"`` (one loop): only ``t``, ``y``, ``y_m`` and ``u``, at half the cost."""
    sc = scenario
    Ts = sc.sample_time
    N = sc.batch
    unc = np.asarray(sc.uncertainty, dtype=np.float64)
    physical = sc.true_params is not None
    var = sc.variations
    if physical == (sc.true_phase is not None):
        msg = "give exactly one of true_params (physical plant) or true_phase (phase-variable plant)"
        raise ParameterError(msg)
    if physical:
        assert sc.true_params is not None
        if var is not None:
            uncs = np.broadcast_to(unc, (len(var),))
            pairs = [physical_matrices(p, float(d)) for p, d in zip(var.params, uncs)]
            A, B = np.array([a for a, _ in pairs]), np.array([b for _, b in pairs])
        else:
            A, B = physical_matrices(sc.true_params, unc)
        tip = np.array([1.0, 1.0, 0.0, 0.0])
        enc: tuple[int, ...] = (0, 1)
        counts = sc.counts_per_rev
    else:
        assert sc.true_phase is not None
        if unc.ndim == 0:
            pm = sc.true_phase.perturbed(float(unc))
            A, B = pm.A, pm.B
        else:
            pms = [sc.true_phase.perturbed(float(d)) for d in unc]
            A, B = np.array([p.A for p in pms]), np.array([p.B for p in pms])
        tip = np.array([1.0, 0.0, 0.0, 0.0])
        enc = (0, 1, 2, 3)
        counts = None  # the paper's full-state measurement
    if N is not None and A.ndim == 2:
        A = np.broadcast_to(A, (N, 4, 4))
        B = np.broadcast_to(B, (N, 4))
    plant = PlantSimulator(
        A,
        B,
        sample_time=Ts,
        batch=N,
        voltage_limit=sc.voltage_limit,
        disturbance=sc.disturbance if var is None else var.disturbance,
        counts_per_rev=counts,
        encoder_states=enc,
        x0=sc.x0,
    )
    limit = sc.voltage_limit if sc.limited_controller else None
    ctrl: UdeSlidingModeController | StateFeedbackController
    if sc.law == "state_feedback":
        ctrl = StateFeedbackController(
            sc.nominal_params, sample_time=Ts, gain=sc.feedback_gain, voltage_limit=limit, batch=N
        )
    elif sc.law == "state_feedback_i":
        assert sc.integral_feedback is not None  # (checked by the scenario)
        K, Ki = sc.integral_feedback
        ctrl = StateFeedbackController(
            sc.nominal_params, sample_time=Ts, gain=K, voltage_limit=limit, batch=N, integral_gain=Ki
        )
    else:
        ctrl = UdeSlidingModeController(
            sc.nominal,
            sc.reference,
            sc.gains,
            batch=N,
            use_ude=sc.use_ude and sc.law == "ude_smc",
            voltage_limit=limit,
            anti_windup=sc.anti_windup,
            switching=sc.switching if sc.law == "smc_bl" else None,
        )
    # The controller maps measurements with its *nominal* model's T.
    est = (
        PhaseEstimator(sc.nominal_params, sample_time=Ts, cutoffs_hz=sc.cutoffs_hz, damping=sc.filter_damping)
        if physical
        else None
    )
    shape = () if N is None else (N,)
    offset: FloatArray | float = 0.0 if var is None else np.asarray(var.encoder_offset, dtype=np.float64)
    first = plant.measure() + offset
    if est is not None:
        est.reset(first)
        ctrl.reset(est.step(first, np.zeros_like(first)))
    else:
        ctrl.reset(first)
    tail = min(sc.steps, round(1.0 / Ts))  # samples of the final window
    if N is None:
        # one loop: plain floats (core/scalar.py), ten times the speed of the arrays below
        (sq1, e1, s1, u1, lim1, n1, f1), rec1 = run_scalar(sc, plant, ctrl, est, record=record, tail=tail)
        vals = (math.sqrt(sq1 / n1), e1, s1, u1, lim1 * Ts, f1)
        rms, max_e, max_s, max_u, at_lim, fin = (np.asarray(v) for v in vals)
        res = SampledResult(Ts, rms, max_e, max_s, max_u, at_lim, fin)
        if record:
            res.trajectories = {k: np.array(v, dtype=np.float64) for k, v in rec1.items()}
        return _finite(res)
    # each run's commands in flight: a ring of the last max(delay) + 1, run i reads its delay back
    # (zeros before the first command arrives); the amplifier's gain is 1 unless varied
    delays = np.broadcast_to(np.asarray(sc.delay_steps if var is None else var.delay_steps, dtype=np.int64), shape)
    ring = np.zeros((int(delays.max()) + 1, *shape))
    runs = np.arange(N)
    gain = 1.0 if var is None else np.broadcast_to(np.asarray(var.amplifier_gain, dtype=np.float64), shape)
    final_e = np.zeros(shape)

    sq = np.zeros(shape)
    max_e = np.zeros(shape)
    max_s = np.zeros(shape)
    max_u = np.zeros(shape)
    at_limit = np.zeros(shape)
    rec: dict[str, list[FloatArray]] = {k: [] for k in ("t", "y", "y_m", "u", "sigma", "e_hat", "z", "z_m")}
    steps = sc.steps
    changes = {math.ceil(t / Ts - 1e-9): g for t, g in sc.gain_changes}
    for i in range(steps):
        if i in changes:
            assert isinstance(ctrl, UdeSlidingModeController)  # (refused with state_feedback)
            ctrl.set_gains(changes[i])
        t = i * Ts
        meas = plant.measure() + offset
        z = est.step(meas) if est is not None else meas
        out = ctrl.step(z, sc.command(t))
        e = rows_times(plant.x, tip) - out.z_m[..., 0]
        ring[i % len(ring)] = out.u
        v = plant.step(gain * ring[(i - delays) % len(ring), runs])
        sq += e * e
        np.maximum(max_e, np.abs(e), out=max_e)
        if i >= steps - tail:
            np.maximum(final_e, np.abs(e), out=final_e)
        np.maximum(max_s, np.abs(out.sigma), out=max_s)
        np.maximum(max_u, np.abs(v), out=max_u)
        if sc.voltage_limit is not None:
            at_limit += np.abs(v) >= sc.voltage_limit
        if record:
            for key, val in (
                ("t", t),
                ("y", e + out.z_m[..., 0]),
                ("y_m", out.z_m[..., 0]),
                ("u", v),
                ("sigma", out.sigma),
                ("e_hat", out.e_hat),
                ("z", z),
                ("z_m", out.z_m),
            ):
                rec[key].append(np.array(val, dtype=np.float64))
    res = SampledResult(
        Ts,
        np.sqrt(sq / steps),
        max_e,
        max_s,
        max_u,
        at_limit * Ts,
        final_e,
    )
    if record:
        res.trajectories = {k: np.array(v) for k, v in rec.items()}
    return _finite(res)


def _finite(res: SampledResult) -> SampledResult:
    """A diverged run's RMS is inf, not nan: it sorts last in a sweep."""
    if not np.all(np.isfinite(res.rms_tracking_error)):
        res.rms_tracking_error = np.where(np.isfinite(res.rms_tracking_error), res.rms_tracking_error, math.inf)
    return res


#: The check of a reference model against the sampled loop: a step this large (rad) ...
FOLLOW_STEP_RAD = 0.02
#: ... on the nominal plant must never ask the amplifier for more than this (V, Quanser's DAC limit).
FOLLOW_MAX_VOLTS = 10.0


def check_followable(
    reference: ReferenceModel,
    gains: Gains,
    *,
    cutoffs_hz: tuple[float, float] = DEFAULT_CUTOFFS_HZ,
    filter_damping: float = 0.9,
    counts_per_rev: int = 4096,
) -> float:
    """The largest abs(u) the sampled loop asks for to follow ``reference`` on a small step; raises
    ParameterError where that reaches the amplifier's limit: the model is faster than this loop
    (its sample time, its quantised encoders, its filtered velocities) can follow.

    A fast model has large gains L = (a - a_m)/b4 on the estimated state, whose quantisation
    noise then fills the amplifier's range: with the state feedback's poles scaled up, 1.75 x
    (poles to 70 rad/s) asks 8.7 V on a 0.02 rad step, 2 x (80 rad/s) 10 V. The run: 1 s of the
    nominal Quanser plant, 4096-count encoders, no disturbance, no limit, the step at t = 0.
    """
    p = QuanserParams()
    sc = SampledScenario(
        phase_model(p),
        reference,
        gains,
        duration=1.0,
        true_params=p,
        voltage_limit=None,
        counts_per_rev=counts_per_rev,
        cutoffs_hz=cutoffs_hz,
        filter_damping=filter_damping,
        command=Command("step", FOLLOW_STEP_RAD),
    )
    peak = float(simulate_sampled(sc).max_abs_voltage)
    if not peak < FOLLOW_MAX_VOLTS:
        msg = (
            f"reference model {reference.name!r} is faster than the loop can follow at Ts={gains.sample_time:g} s: "
            f"on a {FOLLOW_STEP_RAD:g} rad step the law asks {peak:.3g} V (the amplifier gives "
            f"{FOLLOW_MAX_VOLTS:g}), mostly the encoders' quantisation times the model's gains; slow its poles"
        )
        raise ParameterError(msg)
    return peak
