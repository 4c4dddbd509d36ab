"""Velocity from encoder positions: Quanser's filtered derivative, sampled.

``H(s) = wc^2 s / (s^2 + 2 zeta wc s + wc^2)`` per channel (Quanser uses
zeta = 0.9, wc = 2 pi 50 rad/s for the servo and 2 pi 25 rad/s for the arm),
discretised with the bilinear (Tustin) transform at the controller's sample
time, as the controller sees encoder readings only at its samples.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from flexjoint_ros.core.linalg import rows_times
from flexjoint_ros.core.model import QuanserParams, phase_transform
from flexjoint_ros.errors import ParameterError

FloatArray = NDArray[np.float64]

__all__ = ["DEFAULT_CUTOFFS_HZ", "QUANSER_CUTOFFS_HZ", "FilteredDerivative", "PhaseEstimator"]

#: Quanser's cut-offs (servo, arm), Hz.
QUANSER_CUTOFFS_HZ = (50.0, 25.0)
#: This package's default, (servo, arm) Hz. With Quanser's 50/25 Hz the filter's
#: group delay (2 zeta / wc: 11 ms on the arm) makes the UDE loop on the derived
#: plant limit-cycle into the +/-10 V limit at 1 kHz; 100/50 Hz tracks but
#: rings into the limit once a command is two samples late (a loaded machine);
#: 100/100 Hz tracks with up to three samples of delay (README, "Velocity filter").
DEFAULT_CUTOFFS_HZ = (100.0, 100.0)


def check_filter(cutoffs_hz: Sequence[float], *, sample_time: float, damping: float) -> None:
    """The filter's rules, checked without building it (cheap enough for a parameter callback)."""
    cut = list(cutoffs_hz)
    if not cut or not all(isinstance(c, (int, float)) and math.isfinite(c) and c > 0 for c in cut):
        msg = f"cut-off frequencies must be finite and > 0 Hz, got {cut}"
        raise ParameterError(msg)
    nyquist = 0.5 / sample_time
    if any(c >= nyquist for c in cut):
        msg = f"cut-offs {cut} Hz must be below the Nyquist frequency {nyquist:g} Hz"
        raise ParameterError(msg)
    if not math.isfinite(damping) or damping <= 0:
        msg = f"filter damping must be finite and > 0, got {damping!r}"
        raise ParameterError(msg)


class FilteredDerivative:
    """One second-order filtered differentiator per channel.

    ``step(position)`` takes the positions (shape ``(..., channels)``) sampled
    now and returns the velocity estimates at this sample.
    """

    def __init__(
        self,
        cutoffs_hz: Sequence[float],
        *,
        sample_time: float,
        damping: float = 0.9,
    ) -> None:
        check_filter(cutoffs_hz, sample_time=sample_time, damping=damping)
        wc = np.asarray(cutoffs_hz, dtype=np.float64) * 2.0 * math.pi
        # Tustin (bilinear) discretisation, one biquad per channel. Reading a
        # ZOH-discretised filter at the samples is biased low once wc*Ts is not
        # small (the response to each encoder step has decayed by the next sample);
        # the bilinear filter passes a ramp's slope exactly at any cut-off.
        # s = K (z - 1)/(z + 1), K = 2/Ts, in wc^2 s / (s^2 + 2 zeta wc s + wc^2),
        # in closed form: scipy's cont2discrete gives the same (tested) but wakes
        # OpenBLAS's threads, which then spin on the other core during the run.
        K = 2.0 / sample_time
        a0 = K * K + 2.0 * damping * wc * K + wc * wc
        g = wc * wc * K / a0
        self._b = np.stack([g, np.zeros_like(g), -g], axis=-1)  # (channels, 3)
        self._a = np.stack(
            [np.ones_like(g), 2.0 * (wc * wc - K * K) / a0, (K * K - 2.0 * damping * wc * K + wc * wc) / a0], axis=-1
        )  # (channels, 3), a[:, 0] == 1
        self.channels = wc.size
        self._w: FloatArray | None = None

    @property
    def coefficients(self) -> tuple[FloatArray, FloatArray]:
        """``(b, a)`` per channel, shape (channels, 3): ``y = b0 p + w0``, ``w0' = b1 p - a1 y + w1``,
        ``w1' = b2 p - a2 y`` (transposed direct form II, ``a0 = 1``)."""
        return self._b, self._a

    @property
    def state(self) -> FloatArray | None:
        """``[w0, w1]`` per channel; None before the first sample."""
        return self._w

    def reset(self, position: ArrayLike) -> None:
        """Start at rest at ``position`` (no velocity transient at start-up)."""
        p = np.asarray(position, dtype=np.float64)
        # Transposed direct form II at rest: a constant input p gives output 0
        # (b0 + b1 + b2 = 0), so w2 = b2 p and w1 = b1 p + w2.
        b = self._b
        w2 = b[:, 2] * p
        w1 = b[:, 1] * p + w2
        self._w = np.stack([w1, w2], axis=-1)

    def step(self, position: ArrayLike) -> FloatArray:
        p = np.asarray(position, dtype=np.float64)
        if p.shape[-1:] != (self.channels,):
            msg = f"expected {self.channels} positions, got shape {p.shape}"
            raise ParameterError(msg)
        if self._w is None:
            self.reset(p)
        assert self._w is not None
        b, a, w = self._b, self._a, self._w
        y = b[:, 0] * p + w[..., 0]
        w1 = b[:, 1] * p - a[:, 1] * y + w[..., 1]
        w2 = b[:, 2] * p - a[:, 2] * y
        w = np.empty((*y.shape, 2))  # np.stack's result, without its generality (a sample's cost)
        w[..., 0], w[..., 1] = w1, w2
        self._w = w
        return y


class PhaseEstimator:
    """Encoder positions (theta, alpha) to phase variables z, as the controller sees them.

    Velocities come from the :class:`FilteredDerivative` or, when given to
    :meth:`step`, from the caller; ``z = T s`` with the nominal model's ``T``.
    """

    def __init__(
        self,
        params: QuanserParams,
        *,
        sample_time: float,
        cutoffs_hz: Sequence[float] = DEFAULT_CUTOFFS_HZ,
        damping: float = 0.9,
    ) -> None:
        self._TT = np.ascontiguousarray(phase_transform(params).T)
        self.derivative = FilteredDerivative(cutoffs_hz, sample_time=sample_time, damping=damping)

    @property
    def T(self) -> FloatArray:
        """``z = T s``, ``s = [theta, alpha, theta_dot, alpha_dot]`` (the nominal model's)."""
        return self._TT.T

    def reset(self, position: ArrayLike) -> None:
        self.derivative.reset(position)

    def step(self, position: ArrayLike, velocity: ArrayLike | None = None) -> FloatArray:
        p = np.asarray(position, dtype=np.float64)
        v = self.derivative.step(p) if velocity is None else np.asarray(velocity, dtype=np.float64)
        return rows_times(np.concatenate([p, v], axis=-1), self._TT)
