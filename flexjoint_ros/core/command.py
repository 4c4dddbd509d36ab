"""The command ``u_m(t)`` fed to the reference model: step, square, sine or ramp."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from flexjoint_ros.core.validate import finite_positive, short
from flexjoint_ros.errors import ParameterError

FloatArray = NDArray[np.float64]

__all__ = ["COMMAND_SHAPES", "Command"]

COMMAND_SHAPES = ("step", "square", "sine", "ramp")


@dataclass(frozen=True)
class Command:
    """``shape`` is ``step`` (amplitude from t = 0), ``square`` (+/- amplitude,
    starting positive), ``sine`` or ``ramp`` (amplitude * t: the amplitude is a rate, per
    second); ``period`` in seconds (unused by ``step`` and ``ramp``)."""

    shape: str = "step"
    amplitude: float = 1.0
    period: float = 10.0

    def __post_init__(self) -> None:
        if self.shape not in COMMAND_SHAPES:
            msg = f"command shape {short(self.shape)} is not one of {list(COMMAND_SHAPES)}"
            raise ParameterError(msg)
        if not math.isfinite(self.amplitude):
            msg = f"command amplitude must be finite, got {self.amplitude!r}"
            raise ParameterError(msg)
        finite_positive("command period", self.period, " s")

    def __call__(self, t: float) -> float:
        if self.shape == "step":
            return self.amplitude if t >= 0.0 else 0.0
        if self.shape == "ramp":
            return self.amplitude * t if t >= 0.0 else 0.0
        phase = (t % self.period) / self.period
        if self.shape == "square":
            return self.amplitude if phase < 0.5 else -self.amplitude
        return self.amplitude * math.sin(2.0 * math.pi * phase)

    def samples(self, n: int, sample_time: float) -> FloatArray:
        """``u_m`` at ``t = i * sample_time`` for ``i < n``, all at once (as ``__call__``)."""
        t = np.arange(n) * sample_time
        if self.shape == "step":
            return np.full(n, self.amplitude)
        if self.shape == "ramp":
            ramp: FloatArray = np.asarray(self.amplitude * t, dtype=np.float64)
            return ramp
        phase = (t % self.period) / self.period
        if self.shape == "square":
            return np.where(phase < 0.5, self.amplitude, -self.amplitude)
        out: FloatArray = self.amplitude * np.sin(2.0 * math.pi * phase)
        return out
