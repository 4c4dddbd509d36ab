"""Studies of many sampled runs, split into chunks: a Monte Carlo over the rig and the sweep's grid.

A study is a picklable value with ``runs`` and ``run_chunk(start, stop)``:
the per-run parameters and metrics of runs ``start <= i < stop`` as arrays.
Where a chunk starts or ends changes nothing of a run's result, to the bit:
the draws of run ``i`` depend on the seed and ``i`` only (fixed blocks of
:data:`BLOCK` runs, each from its own ``SeedSequence(seed, spawn_key=(block,))``),
and the batched loop computes each run independently of its batch
(``linalg.rows_times``). Who runs the chunks -- this process, or Dask workers --
is the application's business (``app/cluster.py``).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields, replace
from typing import Any, Protocol

import numpy as np
import scipy.special
from numpy.typing import NDArray

from flexjoint_ros.core.command import Command
from flexjoint_ros.core.controller import Gains
from flexjoint_ros.core.filters import DEFAULT_CUTOFFS_HZ
from flexjoint_ros.core.linalg import one_blas_thread
from flexjoint_ros.core.model import PAPER_PLANT, QuanserParams, phase_model, reference_preset
from flexjoint_ros.core.plant import Disturbance
from flexjoint_ros.core.sampled import LAWS, RigVariations, SampledResult, SampledScenario, simulate_sampled
from flexjoint_ros.errors import ParameterError

FloatArray = NDArray[np.float64]

__all__ = [
    "BLOCK",
    "DISTRIBUTIONS",
    "METRICS",
    "RIG_PARAMETERS",
    "MonteCarloStudy",
    "Spread",
    "Study",
    "SweepStudy",
]

#: Runs per block of draws: the unit of the random streams, not of the work.
BLOCK = 1024
DISTRIBUTIONS = ("uniform", "normal", "integers")

_QUANSER = tuple(f.name for f in fields(QuanserParams))
#: Every parameter a Monte Carlo can vary, with its nominal value. The order is
#: the column of its draws: adding a parameter to a spec never changes another's.
RIG_PARAMETERS: dict[str, float] = {
    **{name: float(getattr(QuanserParams(), name)) for name in _QUANSER if name != "Barm"},
    "amplifier_gain": 1.0,
    "disturbance_amplitude": 2.0,  # V
    "disturbance_frequency_hz": 1.0 / (2.0 * math.pi),
    "encoder_offset_theta": 0.0,  # rad
    "encoder_offset_alpha": 0.0,  # rad
    "delay_steps": 0.0,  # whole samples
    "uncertainty": 0.0,  # the paper's perturbation of the phase-variable last row and b4
    "Barm": 0.0,  # the link's own damping, N m s/rad (drawn from a stream of its own: _uniforms)
}
#: The columns drawn in one block of the first stream; those after them have a stream each, so
#: that a parameter added later changes no earlier parameter's draws.
_FIRST_STREAM = len(RIG_PARAMETERS) - 1
_COLUMN = {name: j for j, name in enumerate(RIG_PARAMETERS)}
#: Parameters whose spread is absolute (their nominal is 0 or a count).
_ABSOLUTE = ("encoder_offset_theta", "encoder_offset_alpha", "delay_steps", "uncertainty", "Barm")

#: The per-run metrics every study returns, in this order.
METRICS = (
    "rms_tracking_error",
    "max_abs_tracking_error",
    "final_max_abs_tracking_error",
    "max_abs_voltage",
    "time_at_limit_s",
    "stable",
)


@dataclass(frozen=True)
class Spread:
    """How one parameter is drawn.

    ``uniform``: ``nominal * (1 +/- rel)`` or ``nominal +/- abs``; ``normal``:
    standard deviation ``nominal * rel`` or ``abs``, clipped at 3 standard
    deviations (so a physical parameter stays positive); ``integers``: each of
    ``low .. high`` equally likely (``delay_steps``).
    """

    name: str
    dist: str
    nominal: float
    half_width: float = 0.0  # uniform: half the width; normal: the standard deviation
    low: int = 0
    high: int = 0

    @classmethod
    def parse(cls, name: str, entry: Mapping[str, Any]) -> Spread:
        """One entry of a spec's ``parameters:``, e.g. ``Ks: {dist: uniform, rel: 0.2}``."""
        if name not in RIG_PARAMETERS:
            msg = f"unknown parameter {name!r}; known: {sorted(RIG_PARAMETERS)}"
            raise ParameterError(msg)
        if not isinstance(entry, Mapping):
            msg = f"parameter {name}: give a mapping such as {{dist: uniform, rel: 0.1}}, got {entry!r}"
            raise ParameterError(msg)
        known = {"dist", "rel", "abs", "nominal", "low", "high"}
        extra = sorted(set(map(str, entry)) - known)
        if extra:
            msg = f"parameter {name}: unknown key(s) {extra}; known: {sorted(known)}"
            raise ParameterError(msg)
        dist = entry.get("dist", "uniform")
        if dist not in DISTRIBUTIONS or (dist == "integers") != (name == "delay_steps"):
            allowed = ["integers"] if name == "delay_steps" else ["uniform", "normal"]
            msg = f"parameter {name}: dist must be one of {allowed}, got {dist!r}"
            raise ParameterError(msg)
        nominal = _number(name, "nominal", entry.get("nominal", RIG_PARAMETERS[name]))
        if dist == "integers":
            low, high = (_whole(name, key, entry.get(key, 0)) for key in ("low", "high"))
            if not 0 <= low <= high:
                msg = f"parameter {name}: need 0 <= low <= high, got low={low}, high={high}"
                raise ParameterError(msg)
            return cls(name, dist, nominal, low=low, high=high)
        if ("rel" in entry) == ("abs" in entry):
            msg = f"parameter {name}: give exactly one of rel (a fraction of the nominal) or abs"
            raise ParameterError(msg)
        if "rel" in entry:
            if name in _ABSOLUTE:
                msg = f"parameter {name}: its nominal is {nominal:g}, so give abs, not rel"
                raise ParameterError(msg)
            width = abs(nominal) * _number(name, "rel", entry["rel"])
        else:
            width = _number(name, "abs", entry["abs"])
        if width < 0.0:
            msg = f"parameter {name}: the spread must be >= 0, got {width!r}"
            raise ParameterError(msg)
        spread = cls(name, dist, nominal, half_width=width)
        spread._check_range()
        return spread

    @property
    def extremes(self) -> tuple[float, float]:
        """The smallest and largest value a draw can take."""
        if self.dist == "integers":
            return float(self.low), float(self.high)
        w = self.half_width * (3.0 if self.dist == "normal" else 1.0)
        return self.nominal - w, self.nominal + w

    def _check_range(self) -> None:
        lo, hi = self.extremes
        positive = (self.name in _QUANSER and self.name != "Barm") or self.name in (
            "amplifier_gain",
            "disturbance_frequency_hz",
        )
        if positive and lo <= 0.0:
            msg = f"parameter {self.name}: draws reach {lo:g}, which is not > 0 (narrow the spread)"
            raise ParameterError(msg)
        if self.name == "Barm" and lo < 0.0:
            msg = f"parameter {self.name}: draws reach {lo:g} N m s/rad, which is < 0 (set nominal: and abs: within it)"
            raise ParameterError(msg)
        if self.name == "disturbance_amplitude" and lo < 0.0:
            msg = f"parameter {self.name}: draws reach {lo:g} V, which is < 0 (narrow the spread)"
            raise ParameterError(msg)
        if self.name in ("eta_m", "eta_g") and hi > 1.0:
            msg = f"parameter {self.name}: draws reach {hi:g}, and an efficiency is <= 1"
            raise ParameterError(msg)
        if self.name == "uncertainty" and lo <= -1.0:
            msg = f"parameter {self.name}: draws reach {lo:g}; 1 + uncertainty must stay > 0"
            raise ParameterError(msg)

    def transform(self, u: FloatArray) -> FloatArray:
        """Uniform draws in [0, 1) to this parameter's values, element by element."""
        if self.dist == "uniform":
            out: FloatArray = self.nominal + self.half_width * (2.0 * u - 1.0)
            return out
        if self.dist == "normal":
            # the inverse CDF of uniform draws: a fixed number of draws per run, whatever the values
            z = np.clip(scipy.special.ndtri(u), -3.0, 3.0)
            return np.asarray(self.nominal + self.half_width * z, dtype=np.float64)
        return np.floor(self.low + u * (self.high - self.low + 1)).clip(self.low, self.high)

    def describe(self) -> str:
        if self.dist == "integers":
            return f"integers {self.low}..{self.high}"
        if self.dist == "uniform":
            return f"uniform {self.nominal:g} +/- {self.half_width:g}"
        return f"normal {self.nominal:g}, sd {self.half_width:g} (clipped at 3 sd)"


def _number(name: str, key: str, value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        msg = f"parameter {name}: {key} must be a finite number, got {value!r}"
        raise ParameterError(msg)
    return float(value)


def _whole(name: str, key: str, value: object) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        msg = f"parameter {name}: {key} must be a whole number of samples, got {value!r}"
        raise ParameterError(msg)
    return value


def _uniforms(seed: int, start: int, stop: int) -> FloatArray:
    """Uniform draws of runs ``start .. stop - 1``, one column per rig parameter."""
    cols = len(RIG_PARAMETERS)
    out = np.empty((stop - start, cols))
    for block in range(start // BLOCK, (stop - 1) // BLOCK + 1):
        rng = np.random.Generator(np.random.Philox(np.random.SeedSequence(seed, spawn_key=(block,))))
        draws = np.empty((BLOCK, cols))
        draws[:, :_FIRST_STREAM] = rng.random((BLOCK, _FIRST_STREAM))
        for col in range(_FIRST_STREAM, cols):  # a later parameter: a stream of its own per block
            extra = np.random.SeedSequence(seed, spawn_key=(block, col))
            draws[:, col] = np.random.Generator(np.random.Philox(extra)).random(BLOCK)
        lo, hi = max(start, block * BLOCK), min(stop, (block + 1) * BLOCK)
        out[lo - start : hi - start] = draws[lo - block * BLOCK : hi - block * BLOCK]
    return out


class Study(Protocol):
    """What a chunked study offers its executor."""

    @property
    def runs(self) -> int: ...

    @property
    def parameter_names(self) -> tuple[str, ...]: ...

    def run_chunk(self, start: int, stop: int) -> dict[str, FloatArray]: ...


@dataclass(frozen=True)
class _Loop:
    """The sampled loop every run of a study shares (the shipped set-point demo by default)."""

    law: str = "ude_smc"
    k: float = 5.0
    tau: float = 0.01
    reference: str = "unit_dc"
    command: Command = field(default_factory=lambda: Command("square", 0.35, 5.0))
    duration: float = 10.0
    sample_time: float = 1e-3
    voltage_limit: float | None = 10.0
    counts_per_rev: int | None = 4096
    cutoffs_hz: tuple[float, float] = DEFAULT_CUTOFFS_HZ
    #: a run is stable when max |e| over its last second stays within this (rad): a run that diverges or
    #: rings at the limit is far past it (the sweep's worst: 3.5 rad RMS), a steady offset is not
    stable_tolerance: float = 0.5

    def __post_init__(self) -> None:
        if self.law not in LAWS:
            msg = f"law={self.law!r} is not one of {list(LAWS)}"
            raise ParameterError(msg)
        Gains(self.k, self.tau, self.sample_time)  # refuses bad k, tau, Ts
        reference_preset(self.reference)
        if not isinstance(self.command, Command):
            example = "{shape: square, amplitude: 0.35, period: 5.0}"
            msg = f"loop: command must be a mapping such as {example}, got {self.command!r}"
            raise ParameterError(msg)
        if isinstance(self.duration, bool) or not isinstance(self.duration, (int, float)):
            msg = f"loop: duration must be a number of seconds, got {self.duration!r}"
            raise ParameterError(msg)
        if not math.isfinite(self.duration) or self.duration < self.sample_time:
            msg = f"loop: duration must be finite and at least one sample ({self.sample_time} s), got {self.duration!r}"
            raise ParameterError(msg)
        cut = self.cutoffs_hz
        if len(cut) != 2 or not all(isinstance(c, (int, float)) and math.isfinite(c) and c > 0 for c in cut):
            msg = f"loop: cutoffs_hz must be two positive frequencies [theta, alpha] in Hz, got {list(cut)!r}"
            raise ParameterError(msg)
        if not math.isfinite(self.stable_tolerance) or self.stable_tolerance <= 0.0:
            msg = f"stable_tolerance must be finite and > 0 rad, got {self.stable_tolerance!r}"
            raise ParameterError(msg)


def _metrics(res: SampledResult, tolerance: float) -> dict[str, FloatArray]:
    out = {
        "rms_tracking_error": res.rms_tracking_error,
        "max_abs_tracking_error": res.max_abs_tracking_error,
        "final_max_abs_tracking_error": res.final_max_abs_tracking_error,
        "max_abs_voltage": res.max_abs_voltage,
        "time_at_limit_s": res.time_at_limit,
    }
    finite = np.all([np.isfinite(v) for v in out.values()], axis=0)
    out["stable"] = (finite & (res.final_max_abs_tracking_error <= tolerance)).astype(np.float64)
    return {k: np.asarray(v, dtype=np.float64) for k, v in out.items()}


@dataclass(frozen=True)
class MonteCarloStudy:
    """``runs`` closed loops of the Quanser rig, its parameters drawn per :class:`Spread`."""

    runs: int
    seed: int
    spreads: tuple[Spread, ...]
    loop: _Loop = field(default_factory=_Loop)

    def __post_init__(self) -> None:
        if isinstance(self.runs, bool) or not isinstance(self.runs, int) or self.runs < 1:
            msg = f"runs must be a whole number >= 1, got {self.runs!r}"
            raise ParameterError(msg)
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            msg = f"seed must be a whole number >= 0, got {self.seed!r}"
            raise ParameterError(msg)
        names = [s.name for s in self.spreads]
        if len(set(names)) != len(names):
            msg = f"a parameter is given twice: {sorted(n for n in names if names.count(n) > 1)}"
            raise ParameterError(msg)
        # one sample of the first run, here: a loop option the plant or the controller refuses
        # (a limit, the encoders) is said before any chunk goes to a worker
        one = replace(self.scenario(self.draw(0, 1), 1), duration=self.loop.sample_time)
        with one_blas_thread():
            simulate_sampled(one)

    @classmethod
    def from_spec(cls, spec: Mapping[str, Any], **overrides: Any) -> MonteCarloStudy:
        """A study from a parsed YAML spec (see ``config/montecarlo.yaml``); ``overrides``
        (``runs``, ``seed``, ``duration``, ...) win over the spec's values."""
        if not isinstance(spec, Mapping):
            msg = f"a Monte Carlo spec is a mapping, got {type(spec).__name__}"
            raise ParameterError(msg)
        top = {"runs", "seed", "parameters", "loop"}
        extra = sorted(set(map(str, spec)) - top)
        if extra:
            msg = f"unknown key(s) {extra} in the spec; known: {sorted(top)}"
            raise ParameterError(msg)
        params = spec.get("parameters") or {}
        if not isinstance(params, Mapping):
            msg = f"parameters: give a mapping of parameter name to spread, got {params!r}"
            raise ParameterError(msg)
        spreads = tuple(Spread.parse(str(n), e) for n, e in params.items())
        loop_spec = dict(spec.get("loop") or {})
        loop_keys = {f.name for f in fields(_Loop)}
        for key in [k for k in overrides if k in loop_keys]:
            loop_spec[key] = overrides.pop(key)
        bad = sorted(set(loop_spec) - loop_keys)
        if bad:
            msg = f"unknown loop key(s) {bad}; known: {sorted(loop_keys)}"
            raise ParameterError(msg)
        command = loop_spec.get("command")
        if isinstance(command, Mapping):
            known = {f.name for f in fields(Command)}
            if set(map(str, command)) - known:
                msg = f"loop: command: unknown key(s) {sorted(set(map(str, command)) - known)}; known: {sorted(known)}"
                raise ParameterError(msg)
            loop_spec["command"] = Command(**command)
        if isinstance(loop_spec.get("cutoffs_hz"), list):
            loop_spec["cutoffs_hz"] = tuple(loop_spec["cutoffs_hz"])
        try:
            loop = _Loop(**loop_spec)
        except TypeError as exc:
            raise ParameterError(f"loop: {exc}") from None
        runs = overrides.pop("runs", None)
        seed = overrides.pop("seed", None)
        if overrides:
            msg = f"unknown override(s) {sorted(overrides)}"
            raise ParameterError(msg)
        runs = spec.get("runs", 1000) if runs is None else runs
        seed = spec.get("seed", 0) if seed is None else seed
        return cls(runs=runs, seed=seed, spreads=spreads, loop=loop)

    @property
    def parameter_names(self) -> tuple[str, ...]:
        return tuple(s.name for s in self.spreads)

    def draw(self, start: int, stop: int) -> dict[str, FloatArray]:
        """The drawn parameters of runs ``start .. stop - 1`` (the same whatever the range)."""
        u = _uniforms(self.seed, start, stop)
        return {s.name: s.transform(u[:, _COLUMN[s.name]]) for s in self.spreads}

    def scenario(self, drawn: Mapping[str, FloatArray], n: int) -> SampledScenario:
        """The batch of ``n`` closed loops with these parameters (one value per run each;
        the others nominal)."""
        if n < 1 or any(len(v) != n for v in drawn.values()):
            msg = f"a scenario needs n >= 1 runs and one value per run of each parameter, got n={n}"
            raise ParameterError(msg)
        value = {name: np.full(n, nominal) for name, nominal in RIG_PARAMETERS.items()}
        value.update({k: np.asarray(v, dtype=np.float64) for k, v in drawn.items()})
        rig = [QuanserParams(**{q: float(value[q][i]) for q in _QUANSER}) for i in range(n)]
        variations = RigVariations(
            params=tuple(rig),
            disturbance=Disturbance(value["disturbance_amplitude"], value["disturbance_frequency_hz"]),
            delay_steps=value["delay_steps"].astype(np.int64),
            encoder_offset=np.stack([value["encoder_offset_theta"], value["encoder_offset_alpha"]], axis=-1),
            amplifier_gain=value["amplifier_gain"],
        )
        lp = self.loop
        nominal = QuanserParams()
        return SampledScenario(
            nominal=phase_model(nominal),
            reference=reference_preset(lp.reference),
            gains=[Gains(lp.k, lp.tau, lp.sample_time)] * n,
            duration=lp.duration,
            true_params=nominal,
            uncertainty=list(value["uncertainty"]),
            voltage_limit=lp.voltage_limit,
            counts_per_rev=lp.counts_per_rev,
            cutoffs_hz=lp.cutoffs_hz,
            command=lp.command,
            law=lp.law,
            variations=variations,
        )

    def run_chunk(self, start: int, stop: int) -> dict[str, FloatArray]:
        drawn = self.draw(start, stop)
        with one_blas_thread():
            res = simulate_sampled(self.scenario(drawn, stop - start))
        return {**drawn, **_metrics(res, self.loop.stable_tolerance)}

    def rerun(self, indices: Sequence[int]) -> tuple[dict[str, FloatArray], SampledResult]:
        """Runs ``indices`` again with their trajectories (the worst cases' figures)."""
        rows = [self.draw(i, i + 1) for i in indices]
        drawn = {s.name: np.concatenate([r[s.name] for r in rows]) for s in self.spreads}
        with one_blas_thread():
            return drawn, simulate_sampled(self.scenario(drawn, len(indices)), record=True)

    def with_runs(self, runs: int) -> MonteCarloStudy:
        return replace(self, runs=runs)


@dataclass(frozen=True)
class SweepStudy:
    """The robustness map: every (k, tau, uncertainty) of a grid, unit step, 2 sin t V of disturbance."""

    k: tuple[float, ...]
    tau: tuple[float, ...]
    uncertainty: tuple[float, ...]
    plant: str = "quanser"
    reference: str = "paper"
    sample_time: float = 1e-3
    duration: float = 10.0
    voltage_limit: float | None = 10.0
    counts_per_rev: int | None = 4096
    cutoffs_hz: tuple[float, float] = DEFAULT_CUTOFFS_HZ
    stable_tolerance: float = 0.5

    def __post_init__(self) -> None:
        for kk, tt in itertools.product(self.k, self.tau):
            Gains(kk, tt, self.sample_time)  # refuses bad k, tau first
        reference_preset(self.reference)
        if self.plant not in ("quanser", "paper"):
            msg = f"unknown plant {self.plant!r}; choose 'quanser' or 'paper'"
            raise ParameterError(msg)
        if not self.k or not self.tau or not self.uncertainty:
            msg = "the grid needs at least one k, one tau and one uncertainty"
            raise ParameterError(msg)

    @property
    def grid(self) -> list[tuple[float, float, float]]:
        return list(itertools.product(self.k, self.tau, self.uncertainty))

    @property
    def runs(self) -> int:
        return len(self.k) * len(self.tau) * len(self.uncertainty)

    @property
    def parameter_names(self) -> tuple[str, ...]:
        return ("k", "tau", "uncertainty")

    def run_chunk(self, start: int, stop: int) -> dict[str, FloatArray]:
        cells = self.grid[start:stop]
        if self.plant == "quanser":
            params = QuanserParams()
            kw: dict[str, Any] = {"nominal": phase_model(params), "true_params": params}
        else:
            kw = {"nominal": PAPER_PLANT, "true_phase": PAPER_PLANT}
        scenario = SampledScenario(
            reference=reference_preset(self.reference),
            gains=[Gains(kk, tt, self.sample_time) for kk, tt, _ in cells],
            uncertainty=[u for _, _, u in cells],
            duration=self.duration,
            voltage_limit=self.voltage_limit,
            counts_per_rev=self.counts_per_rev,
            cutoffs_hz=self.cutoffs_hz,
            disturbance=Disturbance(2.0, 1.0 / (2.0 * math.pi)),
            command=Command(),
            **kw,
        )
        with one_blas_thread():
            res = simulate_sampled(scenario)
        columns = np.array(cells, dtype=np.float64).reshape(-1, 3)
        drawn = {name: columns[:, j] for j, name in enumerate(self.parameter_names)}
        return {**drawn, **_metrics(res, self.stable_tolerance)}
