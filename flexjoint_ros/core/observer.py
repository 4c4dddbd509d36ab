"""A model-based state observer: the phase variables from the encoders and the voltage applied.

The filtered derivative (``core/filters.py``) differentiates the quantised encoder angles: one
count of alpha (2 pi / 4096 rad) times Ks/Jarm (about 354 /s^2) is a step of 0.54 in z3, and
its filtered rate z4 swings by hundreds from sample to sample while the tip holds still; the
filter's group delay (2 zeta / wc, 2.9 ms at 100 Hz) is also most of the loop's delay margin.

:class:`KalmanObserver` is a steady-state Kalman filter on the nominal physical model
(eq. 27, ``s = [theta, alpha, theta_dot, alpha_dot]``) extended by an input disturbance ``d``
(V, a random walk) that enters with the voltage, ``s_dot = A s + B (u + d)``: the 40 %
uncertainty of the paper's plant in the input's row and the disturbance are matched, so ``d``
carries them and the velocities are not biased by them. It is driven by the voltage applied
over each interval (:meth:`KalmanObserver.applied`) and corrects on the encoder angles with
their quantisation noise (variance q^2 / 12). Two things come from each sample's own stamp:

* the interval since the last corrected sample (the runtime corrects on a sample that never
  arrived at the angles interpolated from its neighbours, as it does for the filter: predicted
  over with the one-sample gain, the estimate lost track when a tenth of the samples were skipped);
* the state handed to the law is predicted to the time its command takes effect: the
  measurement's age (``now - stamp``) plus the command's way back (``command_latency``), under
  the voltage already applied (a Smith-style predictor). A late sample then gives the law a
  state for *now*, not for the moment it was taken.

``z = T s`` with the nominal model's ``T`` (``core/model.py``), as the filter's estimator gives.
"""

from __future__ import annotations

import math
from collections import deque
from functools import lru_cache

import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike, NDArray

from flexjoint_ros.core.linalg import expm, one_blas_thread
from flexjoint_ros.core.model import QuanserParams, phase_transform, physical_state_space
from flexjoint_ros.core.validate import finite_positive
from flexjoint_ros.errors import ParameterError

FloatArray = NDArray[np.float64]

__all__ = ["DEFAULT_DISTURBANCE_RATE", "KalmanObserver", "kalman_gain"]

#: The disturbance state's random-walk intensity, V / sqrt(s): its estimate follows the
#: paper's 2 sin t and the 40 % uncertainty within a few ms, and is quiet at rest.
DEFAULT_DISTURBANCE_RATE = 10.0
#: The velocities' own process noise, rad/s / sqrt(s): the unmodelled rest (friction, the link).
VELOCITY_NOISE = 2.0
#: The longest prediction ahead, s: beyond it a sample is history (the runtime's stale rule).
MAX_AHEAD = 0.05


def _extended(params: QuanserParams) -> tuple[FloatArray, FloatArray]:
    """``(A, B)`` of ``x = [s, d]``, ``x_dot = A x + B u``."""
    A, B = physical_state_space(params)
    Ax = np.zeros((5, 5))
    Ax[:4, :4] = A
    Ax[:4, 4] = B
    Bx = np.zeros(5)
    Bx[:4] = B
    return Ax, Bx


def _zoh(A: FloatArray, B: FloatArray, h: float) -> tuple[FloatArray, FloatArray]:
    n = A.shape[0]
    M = np.zeros((n + 1, n + 1))
    M[:n, :n], M[:n, n] = A, B
    E = expm(M * h)
    return E[:n, :n], E[:n, n]


#: The segments between two command landings, s, are cached at this resolution; every one up to
#: SEGMENTS_AHEAD sample periods long is made when the observer is built.
SEGMENT_STEP = 1e-5
SEGMENTS_AHEAD = 2


def _segment_table(A: FloatArray, B: FloatArray, sample_time: float) -> dict[int, tuple[FloatArray, FloatArray]]:
    """``{n: zoh(n SEGMENT_STEP)}`` for every n from 0 to SEGMENTS_AHEAD sample periods: one exponential,
    then the step applied once more each (``exp(M n h) = exp(M h)^n``). Made lazily, each new length
    cost a 6 x 6 exponential, 63 us here, and a jittery start met a new one or two at nearly every
    sample for its first few hundred: the observer's loop then came late where it was least able to."""
    A1, B1 = _zoh(A, B, SEGMENT_STEP)
    Ak, Bk = np.eye(len(B)), np.zeros(len(B))  # (no time: x as it is)
    table = {0: (Ak, Bk)}
    for k in range(1, round(SEGMENTS_AHEAD * sample_time / SEGMENT_STEP) + 1):
        Ak, Bk = A1 @ Ak, A1 @ Bk + B1  # one more step under the same held voltage
        table[k] = (Ak, Bk)
    return table


@lru_cache(maxsize=16)
def kalman_gain(
    params: QuanserParams, sample_time: float, counts_per_rev: int, disturbance_rate: float
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """``(Ad, Bd, K)``: the extended model per sample and the steady-state Kalman gain (the
    a-posteriori form, ``x += K (y - C x)``), from the discrete algebraic Riccati equation."""
    A, B = _extended(params)
    Ad, Bd = _zoh(A, B, sample_time)
    C = np.zeros((2, 5))
    C[0, 0] = C[1, 1] = 1.0
    q = 2.0 * math.pi / counts_per_rev
    # a whole count, not q^2 / 12: at low speed the rounding error is not white but follows the angle
    R = np.eye(2) * q * q
    # continuous white noise on the velocities and on d, sampled (first order in Ts)
    Q = np.diag([0.0, 0.0, VELOCITY_NOISE**2, VELOCITY_NOISE**2, disturbance_rate**2]) * sample_time
    with one_blas_thread():
        P = scipy.linalg.solve_discrete_are(Ad.T, C.T, Q, R)  # the a-priori covariance
        K = P @ C.T @ np.linalg.inv(C @ P @ C.T + R)
    return Ad, Bd, K


class KalmanObserver:
    """The extended-state Kalman observer of the module doc, on the plant's sample clock.

    Times are seconds on the clock the plant stamps with (``now`` included): ``step`` takes the
    sample's stamp and the time it is handled, ``applied`` the time a command was sent. A
    command is taken to reach the amplifier ``command_latency`` after it was sent (None: the
    median age of the last measurements, the way out taken to be as long as the way in).
    """

    def __init__(
        self,
        params: QuanserParams,
        *,
        sample_time: float,
        counts_per_rev: int = 4096,
        disturbance_rate: float = DEFAULT_DISTURBANCE_RATE,
        command_latency: float | None = None,
    ) -> None:
        self.sample_time = finite_positive("sample_time", sample_time, " s")
        finite_positive("disturbance_rate", disturbance_rate, " V/sqrt(s)")
        if command_latency is not None and not (math.isfinite(command_latency) and 0.0 <= command_latency <= MAX_AHEAD):
            msg = f"command_latency must be in [0, {MAX_AHEAD}] s, got {command_latency!r}"
            raise ParameterError(msg)
        self.command_latency = command_latency
        self._A, self._B = _extended(params)
        self._Ad, self._Bd, self._K = kalman_gain(params, self.sample_time, int(counts_per_rev), disturbance_rate)
        self._TT = np.ascontiguousarray(phase_transform(params).T)
        self._segments = _segment_table(self._A, self._B, self.sample_time)
        self._segments[round(self.sample_time / SEGMENT_STEP)] = (self._Ad, self._Bd)  # a whole sample: as corrected
        self.x = np.zeros(5)
        self._t: float | None = None  # the time of x: the last corrected sample's stamp
        #: (time the command reaches the amplifier, volts), oldest first; the first is the one held
        self._commands: deque[tuple[float, float]] = deque([(-math.inf, 0.0)], maxlen=256)
        self._ages: deque[float] = deque(maxlen=64)
        self._latency = 0.0 if command_latency is None else command_latency
        self._typical_age = 0.0
        self._round_trip: float | None = None

    @property
    def T(self) -> FloatArray:
        return self._TT.T

    @property
    def disturbance(self) -> float:
        """The input disturbance estimate d, V (the uncertainty and the disturbance, matched)."""
        return float(self.x[4])

    @property
    def latency(self) -> float:
        """The command's way to the amplifier as used now, s."""
        return self._latency

    def set_round_trip(self, seconds: float | None) -> None:
        """The time from a sample to its command acting, as measured (the runtime: from the plant's
        reports of the commands it applied), or None: unknown. Without ``command_latency``, the
        command's way back is then taken as this less the samples' typical age, not as their age again."""
        self._round_trip = None if seconds is None else min(max(float(seconds), 0.0), 2 * MAX_AHEAD)

    def reset(self, position: ArrayLike, t: float, velocity: ArrayLike | None = None) -> None:
        """Start at ``position`` at time ``t`` (and ``velocity``, else at rest); the disturbance
        estimate is kept once started (a gap does not change what acts on the joint)."""
        p = np.asarray(position, dtype=np.float64)
        d = self.x[4] if self._t is not None else 0.0
        v = np.zeros(2) if velocity is None else np.asarray(velocity, dtype=np.float64)
        self.x = np.array([p[0], p[1], v[0], v[1], d])
        self._t = t
        # the voltage held now goes on; commands timed on a clock before the reset are forgotten
        self._commands = deque([(-math.inf, self._commands[-1][1])], maxlen=256)

    def applied(self, volts: float, now: float) -> None:
        """A command sent at ``now``: it holds from ``now + latency`` on."""
        at = now + self._latency
        c = self._commands
        while len(c) > 1 and c[-1][0] >= at:  # a later estimate of the latency: the newer command wins
            c.pop()
        c.append((at, float(volts)))

    def held(self, volts: float) -> None:
        """The plant says it has held ``volts`` since the last corrected sample (a plant that has
        applied none of the commands: 0 V): the commands sent before are forgotten, not predicted over."""
        self._commands = deque([(-math.inf, float(volts))], maxlen=256)

    def _segment(self, h: float) -> tuple[FloatArray, FloatArray]:
        key = round(h / SEGMENT_STEP)  # a cache of at most a few thousand small exponentials
        if (m := self._segments.get(key)) is None:
            m = self._segments[key] = _zoh(self._A, self._B, key * SEGMENT_STEP)
        return m

    def _advance(self, x: FloatArray, t0: float, t1: float) -> FloatArray:
        """x at t0 to t1, the voltage switching where the commands reached the amplifier."""
        c = self._commands
        while len(c) > 1 and c[1][0] <= t0:
            c.popleft()  # held from before t0: the first entry is the voltage at t0
        u, t = c[0][1], t0
        for at, v in c:
            if at <= t:
                u = v
                continue
            if at >= t1:
                break
            A, B = self._segment(at - t)
            x = A @ x + B * u
            t, u = at, v
        if t1 > t:
            A, B = self._segment(t1 - t)
            x = A @ x + B * u
        return x

    def predict(self, t: float) -> None:
        """To time ``t`` without a measurement (a sample that never arrived)."""
        assert self._t is not None
        self.x, self._t = self._advance(self.x, self._t, t), t

    def correct(self, position: ArrayLike, t: float) -> None:
        """To the sample at ``t``, corrected on its encoder angles."""
        p = np.asarray(position, dtype=np.float64)
        if self._t is None:
            self.reset(p, t)
            return
        x = self._advance(self.x, self._t, t)
        x += self._K @ (p - x[:2])
        self.x, self._t = x, t

    def step(self, position: ArrayLike, t: float, now: float) -> FloatArray:
        """Correct on the sample stamped ``t`` (handled at ``now``); the phase variables when the
        command computed from them reaches the amplifier, ``now + latency``."""
        age = min(max(now - t, 0.0), MAX_AHEAD)
        self._ages.append(age)
        self._typical_age = float(np.median(self._ages))
        if self.command_latency is None:
            trip = self._round_trip
            # the trip is measured to within half a sample: the way back is taken longer than the way
            # in only by what the trip shows beyond that (taken as is, 2 x 4 ms went 22 % past, not 20 %)
            way_back = -math.inf if trip is None else trip - self._typical_age - 0.5 * self.sample_time
            self._latency = min(max(self._typical_age, way_back), MAX_AHEAD)
        if self._t is None or t > self._t:  # (a timer stepping twice on one sample corrects once)
            self.correct(position, t)
        else:
            t = self._t
        ahead = t + self._typical_age + self._latency
        if ahead <= t:
            return self.x[:4] @ self._TT
        return self._advance(self.x, t, ahead)[:4] @ self._TT

    def phase(self) -> FloatArray:
        """The phase variables at the last corrected sample (no prediction)."""
        return self.x[:4] @ self._TT

    def phase_ahead(self) -> FloatArray:
        """The phase variables predicted by the typical round trip from the estimate's time, as
        :meth:`step` hands them to the law: what a sample caught up over gets (the law's steps all
        see the state the same time ahead; at the estimate itself a loop missing one sample in ten
        ran away)."""
        assert self._t is not None
        return self._advance(self.x, self._t, self._t + self._typical_age + self._latency)[:4] @ self._TT
