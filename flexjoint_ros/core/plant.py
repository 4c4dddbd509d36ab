"""Sampled simulation of a linear joint with the voltage held over each sample.

``PlantSimulator`` advances ``x_dot = A x + B (sat(V) + d(t))`` by one sample
exactly: the held voltage and the sinusoidal disturbance
``d(t) = amplitude * sin(omega t)`` are folded into one matrix exponential,
computed once per parameter set, so a step is a matrix product. It runs ``N``
plants at once (state shape ``(N, n)``), each with its own ``A`` and ``B`` if
wanted, so a parameter sweep is one vectorised simulation.

Encoders: ``measure()`` returns the encoder-read states quantised to
``2 pi / counts_per_rev`` (4096 counts/rev on the Quanser hardware).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from flexjoint_ros.core.linalg import expm, rows_times
from flexjoint_ros.core.validate import finite_positive
from flexjoint_ros.errors import ParameterError

FloatArray = NDArray[np.float64]

__all__ = ["Disturbance", "PlantSimulator", "quantize"]


@dataclass(frozen=True)
class Disturbance:
    """A matched input disturbance ``amplitude * sin(2 pi frequency_hz t)``, volts.

    The paper's ``d(t) = 2 sin t`` is ``Disturbance(2.0, 1 / (2 pi))``. Arrays
    of shape ``(N,)`` give each plant of a batch its own (a Monte Carlo's draws).
    """

    amplitude: float | FloatArray = 2.0
    frequency_hz: float | FloatArray = 1.0 / (2.0 * math.pi)

    def __post_init__(self) -> None:
        for name in ("amplitude", "frequency_hz"):
            v = getattr(self, name)
            a = np.asarray(v, dtype=np.float64)
            if a.ndim > 1 or not np.all(np.isfinite(a)) or np.any(a < 0.0):
                msg = f"disturbance {name} must be finite and >= 0 (a number, or one per run), got {v!r}"
                raise ParameterError(msg)

    @property
    def per_run(self) -> bool:
        """True when amplitude or frequency is given per plant of a batch."""
        return bool(np.ndim(self.amplitude) or np.ndim(self.frequency_hz))

    @property
    def omega(self) -> float | FloatArray:
        return 2.0 * math.pi * self.frequency_hz

    def __call__(self, t: ArrayLike) -> FloatArray:
        return self.amplitude * np.sin(self.omega * np.asarray(t, dtype=np.float64))


NO_DISTURBANCE = Disturbance(0.0, 0.0)


def quantize(x: ArrayLike, counts_per_rev: int) -> FloatArray:
    """Round angles (rad) to the encoder resolution ``2 pi / counts_per_rev``."""
    res = 2.0 * math.pi / counts_per_rev
    return np.round(np.asarray(x, dtype=np.float64) / res) * res


class PlantSimulator:
    """N linear plants advanced exactly by one sample per :meth:`step`.

    ``A`` has shape ``(n, n)`` or ``(N, n, n)``, ``B`` shape ``(n,)`` or ``(N, n)``.
    ``encoder_states`` are the indices of the states the encoders read
    (``(0, 1)`` for theta and alpha); ``counts_per_rev=None`` turns quantisation
    off. ``voltage_limit=None`` turns saturation off.
    """

    def __init__(
        self,
        A: ArrayLike,
        B: ArrayLike,
        *,
        sample_time: float,
        batch: int | None = None,
        voltage_limit: float | None = 10.0,
        disturbance: Disturbance = NO_DISTURBANCE,
        counts_per_rev: int | None = 4096,
        encoder_states: tuple[int, ...] = (0, 1),
        x0: ArrayLike | None = None,
        substeps: int = 1,
    ) -> None:
        A = np.asarray(A, dtype=np.float64)
        B = np.asarray(B, dtype=np.float64)
        n = A.shape[-1]
        if A.shape[-2:] != (n, n) or B.shape[-1] != n:
            msg = f"A must be (n, n) or (N, n, n) and B (n,) or (N, n); got {A.shape}, {B.shape}"
            raise ParameterError(msg)
        sample_time = finite_positive("sample_time", sample_time, " s")
        if voltage_limit is not None:
            voltage_limit = finite_positive("voltage_limit", voltage_limit, " V")
        if counts_per_rev is not None and (int(counts_per_rev) != counts_per_rev or counts_per_rev < 4):
            msg = f"counts_per_rev must be an integer >= 4, got {counts_per_rev!r}"
            raise ParameterError(msg)
        self.n = n
        self.batch = batch
        self.Ts = float(sample_time)
        self.voltage_limit = voltage_limit
        self.disturbance = disturbance
        #: False: the disturbance does not act (a rig at rest before its run: the stand-in board)
        self.disturbance_on = True
        self.counts_per_rev = counts_per_rev
        self.encoder_states = tuple(encoder_states)
        # Augmented generator over [x, V, sin(wt), cos(wt)]: one expm gives the
        # exact response to a held V and to the sinusoid over the sample.
        w = disturbance.omega
        lead = np.broadcast_shapes(A.shape[:-2], B.shape[:-1], np.shape(disturbance.amplitude), np.shape(w))
        G = np.zeros((*lead, n + 3, n + 3))
        G[..., :n, :n] = A
        G[..., :n, n] = B
        G[..., :n, n + 1] = B * np.asarray(disturbance.amplitude, dtype=np.float64)[..., None]
        G[..., n + 1, n + 2] = w
        G[..., n + 2, n + 1] = -w
        E = expm(G * self.Ts)
        self._PhiT = np.ascontiguousarray(np.swapaxes(E[..., :n, :n], -1, -2))
        self._Gamma = E[..., :n, n].copy()
        self._GammaW = E[..., :n, n + 1 :].copy()
        if int(substeps) != substeps or substeps < 1:
            msg = f"substeps must be an integer >= 1, got {substeps!r}"
            raise ParameterError(msg)
        self.substeps = int(substeps)
        if self.substeps > 1:
            # Voltage piecewise constant over M equal parts of the sample:
            # x' = Phi x + sum_i Phi_s^(M-1-i) Gamma_s v_i + (disturbance), exactly.
            Es = expm(G[..., : n + 1, : n + 1] * (self.Ts / self.substeps))
            Phi_s, Gamma_s = Es[..., :n, :n], Es[..., :n, n]
            cols = [Gamma_s]
            for _ in range(self.substeps - 1):
                cols.append(np.einsum("...ij,...j->...i", Phi_s, cols[-1]))
            self._GsT = np.ascontiguousarray(np.stack(cols[::-1], axis=-2))  # (..., M, n)
        self._per_plant = len(lead) > 0
        self._sines_per_plant = disturbance.per_run
        if self._per_plant and (batch is None or lead != (batch,)):
            msg = f"per-plant A/B of leading shape {lead} need batch={lead[0]}, got batch={batch}"
            raise ParameterError(msg)
        self.reset(np.zeros(n) if x0 is None else x0)

    @property
    def transition(self) -> tuple[FloatArray, FloatArray, FloatArray]:
        """``(Phi, Gamma, GammaW)`` of one sample: ``x' = Phi x + Gamma v + GammaW [sin wt, cos wt]``."""
        return np.swapaxes(self._PhiT, -1, -2), self._Gamma, self._GammaW

    def reset(self, x0: ArrayLike, t0: float = 0.0) -> None:
        shape = (self.n,) if self.batch is None else (self.batch, self.n)
        self.x = np.broadcast_to(np.asarray(x0, dtype=np.float64), shape).copy()
        self._t0 = float(t0)
        self.t = self._t0
        self.steps = 0
        self.saturated = 0 if self.batch is None else np.zeros(self.batch, dtype=np.int64)

    def saturate(self, v: ArrayLike) -> FloatArray:
        v = np.asarray(v, dtype=np.float64)
        if self.voltage_limit is None:
            return v
        # np.clip's own: max then min (np.clip's dispatch costs more than the loop's sample of it)
        clipped: FloatArray = np.minimum(np.maximum(v, -self.voltage_limit), self.voltage_limit)
        return clipped

    def step(self, v: ArrayLike) -> FloatArray:
        """Hold voltage ``v`` for one sample; return the voltage actually applied.

        With ``substeps=M``, ``v`` may instead have a last axis of length M: the
        voltages over M equal parts of the sample (a command arriving mid-sample).
        """
        v_raw = np.asarray(v, dtype=np.float64)
        v_app = self.saturate(v_raw)
        if self._sines_per_plant:
            wt_n = self.disturbance.omega * self.t
            sc = np.stack([np.sin(wt_n), np.cos(wt_n)], axis=-1)
        else:
            wt = float(self.disturbance.omega) * self.t
            sc = np.array([math.sin(wt), math.cos(wt)])
        piecewise = (
            self.substeps > 1 and v_app.shape[-1:] == (self.substeps,) and v_app.ndim == (self.batch is not None) + 1
        )
        x = rows_times(self.x, self._PhiT)
        if piecewise:
            self.saturated = self.saturated + np.any(v_app != v_raw, axis=-1)
            x += rows_times(v_app, self._GsT)
        else:
            self.saturated = self.saturated + (v_app != v_raw)
            x += v_app[..., None] * self._Gamma
        if self.disturbance_on:
            self.x = x + (rows_times(sc, np.swapaxes(self._GammaW, -1, -2)) if self._per_plant else self._GammaW @ sc)
        else:
            self.x = x
        self.steps += 1
        self.t = self._t0 + self.steps * self.Ts  # no drift from summing Ts
        return v_app

    def measure(self) -> FloatArray:
        """The encoder readings: the encoder states, quantised."""
        pos = self.x[..., list(self.encoder_states)]
        return pos if self.counts_per_rev is None else quantize(pos, self.counts_per_rev)
