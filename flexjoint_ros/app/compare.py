"""``flexjoint compare``: the UDE sliding-mode law beside the sliding-mode baselines and the
courseware's full-state feedback (with and without integral action), on the same plant,
uncertainty, disturbance and amplifier, every law aimed at the same closed loop.

Each run is the package's sampled loop (core/sampled.py: the physical Quanser model, 4096-count
encoders, the 100/100 Hz velocity filter, the +/-10 V limit in plant and controller, 1 kHz),
offline and exact per sample. The laws:

* ``ude_smc``: the paper's law (its equivalent control and the UDE);
* ``smc``: its equivalent control alone (the UDE left out; no switching term);
* ``smc_bl``: the classical sliding mode, the equivalent control and a boundary-layer switching
  term ``-eta sat(s/phi)`` (eta = 4 V, twice the paper's disturbance; phi = 0.04 V s, so that
  inside the layer its gain eta/phi is the UDE's 1/tau);
* ``state_feedback``: the courseware's ``u = K (x_d - s)``, K placed at ``--poles``;
* ``state_feedback_i``: the servo form with integral action on the tip error, ``u = -K s + Ki xi``,
  placed at ``--poles`` and a fifth pole at -15 rad/s (core/statefeedback.py).

Two families of runs:

* **matched** (printed first): the sliding-mode laws follow a unit-DC reference model with the
  state feedback's poles, so every law aims at the same nominal closed loop;
* **shipped**: the sliding-mode laws follow the shipped ``unit_dc`` model (dominant poles near
  -2 rad/s): what the choice of reference model costs. The state feedback's rows are the same
  runs in both.

Each family crosses the plant's uncertainty (0 / 20 / 40 %) with the paper's disturbance (2 sin t V,
on or off) on two set-points of the tip, 8 s each: the courseware's +/-20 degree square wave
(4 s period; the matched family also with one sample of transport delay), and a ramp at the
paper's tip rate (160/560 rad/s). Per run: the errors of the true tip to the set-point, to the
law's own target (the sliding-mode laws: their reference model's output; state feedback: the
nominal closed loop's response to the same set-point) and the disturbance's cost (RMS with it
minus RMS without, same law, uncertainty and delay).
"""

from __future__ import annotations

import functools
import itertools
import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from flexjoint_ros.app.agg import pyplot
from flexjoint_ros.core.command import Command
from flexjoint_ros.core.controller import Gains, discretize_zoh
from flexjoint_ros.core.model import (
    UNIT_DC_REFERENCE,
    QuanserParams,
    ReferenceModel,
    phase_model,
    physical_state_space,
    rig_preset,
    unit_dc_reference,
)
from flexjoint_ros.core.plant import Disturbance
from flexjoint_ros.core.sampled import LAWS, SampledScenario, simulate_sampled
from flexjoint_ros.core.statefeedback import design_poles, place_gain, place_integral_gain
from flexjoint_ros.errors import ParameterError, RunError

__all__ = [
    "AMPLITUDE",
    "COMPARE_LAWS",
    "FAMILIES",
    "PERIOD",
    "RAMP_RATE",
    "SETTLING_BAND",
    "format_ros",
    "format_table",
    "format_tables",
    "run_compare",
    "set_point_command",
]

AMPLITUDE = math.radians(20.0)  # the courseware's +/-20 degrees
PERIOD, DURATION, TS = 4.0, 8.0, 1e-3
RAMP_RATE = 160.0 / 560.0  # rad/s: the paper's reference model's tip rate per unit u_m (b_m4 / -a_m2)
SET_POINTS = ("square", "ramp")
UNCERTAINTIES = (0.0, 0.2, 0.4)
SETTLING_BAND = 0.02  # of the step: the settling time is the last time outside +/- 2 %
COMPARE_LAWS = ("ude_smc", "smc", "smc_bl", "state_feedback", "state_feedback_i")
SLIDING = ("ude_smc", "smc", "smc_bl")  # the laws that follow a reference model
FAMILIES = ("matched", "shipped")
DEFAULT_POLES = (20.0, 0.6, 30.0, 40.0)  # the courseware's [wn, zeta, p3, p4]
LAW_NAMES = {
    "ude_smc": "UDE sliding mode",
    "smc": "equivalent control only",
    "smc_bl": "SMC, boundary layer",
    "state_feedback": "state feedback",
    "state_feedback_i": "state fb + integral",
}


def set_point_command(set_point: str) -> Command:
    return Command("square", AMPLITUDE, PERIOD) if set_point == "square" else Command("ramp", RAMP_RATE)


def _settling(t: np.ndarray, e: np.ndarray, step: float) -> float | None:
    """The last time |e| is outside the band, counted from 0; None if it never settles."""
    outside = np.nonzero(np.abs(e) > SETTLING_BAND * step)[0]
    if outside.size == 0:
        return 0.0
    return float(t[outside[-1] + 1]) if outside[-1] + 1 < len(e) else None


def _metrics(
    t: np.ndarray, y: np.ndarray, u: np.ndarray, r: np.ndarray, *, step: bool = True, target: np.ndarray | None = None
) -> dict[str, Any]:
    """Of the tip against the set-point (and its own target); overshoot and settling of the first
    step (a square wave only)."""
    e = y - r
    overshoot: float | None = None
    settling: float | None = None
    if step:
        first = t < PERIOD / 2  # the first step, 0 -> +A
        overshoot = 100.0 * max(0.0, float(np.max(y[first])) - AMPLITUDE) / AMPLITUDE
        settling = _settling(t[first], e[first], AMPLITUDE)
    out = {
        "rms_error_rad": float(np.sqrt(np.mean(e**2))),
        "max_abs_error_rad": float(np.max(np.abs(e))),
        "max_abs_voltage_v": float(np.max(np.abs(u))),
        "time_at_limit_s": float(np.sum(np.abs(u) >= 10.0) * TS),
        "overshoot_pct": overshoot,
        "settling_time_s": settling,
        "energy_v2s": float(np.sum(u**2) * TS),
    }
    if target is not None:
        d = y - target
        out["target_rms_error_rad"] = float(np.sqrt(np.mean(d**2)))
        out["target_max_abs_error_rad"] = float(np.max(np.abs(d)))
    return out


class _Design:
    """The laws' designs on a rig's nominal model and one set of poles."""

    def __init__(self, rig: QuanserParams, poles: Sequence[float]) -> None:
        self.rig = rig
        self.poles = tuple(float(v) for v in poles)
        A, B = physical_state_space(rig)
        placed = design_poles(self.poles)  # ParameterError names feedback_poles and the rule
        self.K = tuple(float(v) for v in place_gain(A, B, placed))
        K, Ki = place_integral_gain(A, B, placed)
        self.K_i, self.Ki = tuple(float(v) for v in K), Ki
        self.references: dict[str, ReferenceModel] = {
            "matched": unit_dc_reference(self.poles, "matched"),
            "shipped": UNIT_DC_REFERENCE,
        }
        self._A, self._B = A, B
        self._responses: dict[tuple[str, bytes], np.ndarray] = {}

    def scenario(
        self, law: str, family: str, uncertainty: float, disturbance: bool, delay: int, set_point: str
    ) -> SampledScenario:
        return SampledScenario(
            phase_model(self.rig),
            self.references[family],
            Gains(5.0, 0.01, TS),  # the shipped k and tau
            duration=DURATION,
            true_params=self.rig,
            nominal_params=self.rig,
            uncertainty=uncertainty,
            disturbance=Disturbance(2.0 if disturbance else 0.0, 1.0 / (2.0 * math.pi)),
            delay_steps=delay,
            command=set_point_command(set_point),
            law=law,
            feedback_gain=self.K,  # type: ignore[arg-type]
            integral_feedback=(self.K_i, self.Ki),  # type: ignore[arg-type]
        )

    def nominal_response(self, law: str, r: np.ndarray) -> np.ndarray:
        """The tip of the nominal closed loop of a state-feedback law (no limit, exact state, ZOH
        set-point): the target it is designed to follow (kept per law and set-point)."""
        key = (law, r.tobytes())
        if key not in self._responses:
            self._responses[key] = self._response(law, r)
        return self._responses[key]

    def _response(self, law: str, r: np.ndarray) -> np.ndarray:
        A, B = self._A, self._B
        if law == "state_feedback":
            K = np.asarray(self.K)
            Acl, Bcl = A - np.outer(B, K), B * K[0]
        else:
            K = np.asarray(self.K_i)
            Acl = np.zeros((5, 5))
            Acl[:4, :4] = A - np.outer(B, K)
            Acl[:4, 4] = B * self.Ki
            Acl[4, :2] = -1.0
            Bcl = np.zeros(5)
            Bcl[4] = 1.0
        Ad, Bd = discretize_zoh(Acl, Bcl, TS)
        x = np.zeros(len(Bd))
        y = np.empty(len(r))
        for i, ri in enumerate(r.tolist()):
            y[i] = x[0] + x[1]
            x = Ad @ x + Bd * ri
        return y


def _grid(family: str) -> list[tuple[str, float, bool, int]]:
    """(set-point, uncertainty, disturbance, delay) of a family: the shipped model's without the delay
    cases (the matched family shows what a sample of delay does)."""
    delays = (0, 1) if family == "matched" else (0,)
    cases = [("square", u, d, n) for u in UNCERTAINTIES for d in (True, False) for n in delays]
    return cases + [("ramp", u, d, 0) for u in UNCERTAINTIES for d in (True, False)]


def run_compare(
    out: Path,
    *,
    plots: bool = True,
    laws: Sequence[str] = COMPARE_LAWS,
    ros: bool = False,
    quiet: bool = True,
    poles: Sequence[float] = DEFAULT_POLES,
    rig: str = "paper",
) -> dict[str, Any]:
    """Every law on every scenario of both families; writes ``compare.json`` (and the figures).

    With ``ros``, each of the nodes' laws also runs once as a closed loop through the nodes
    (``flexjoint run``, lockstep as fast as it can, the shipped plant and reference model: 40 %
    uncertainty, the paper's disturbance, no delay), recorded into ``out/ros_<law>/``; its figures of
    merit are computed from the bag and set beside the offline run of the same scenario."""
    laws = list(laws)
    for law in laws:
        if law not in COMPARE_LAWS:
            msg = f"--laws: {law!r} is not one of {list(COMPARE_LAWS)}"
            raise ParameterError(msg)
    if ros and rig != "paper":
        msg = "--ros runs the nodes, whose plant is the paper's rig: it excludes --rig " + rig
        raise ParameterError(msg)
    design = _Design(rig_preset(rig), poles)
    # each law on each case once (state feedback has no reference model: one run serves both families)
    tasks = list(
        dict.fromkeys(
            (family if law in SLIDING else "matched", law, *case)
            for family in FAMILIES
            for law in laws
            for case in _grid(family)
        )
    )
    results = dict(zip(tasks, _map(functools.partial(_one, design), tasks)))
    runs: list[dict[str, Any]] = []
    traces: dict[tuple[str, str, str, float, bool, int], dict[str, np.ndarray]] = {}
    for family in FAMILIES:
        for law, case in itertools.product(laws, _grid(family)):
            row, trace = results[(family if law in SLIDING else "matched", law, *case)]
            sp, unc, dist, delay = case
            runs.append({"family": family, "set_point": sp, "law": law, "uncertainty": unc, "disturbance": dist,
                         "delay_samples": delay, **row})  # fmt: skip
            if trace is not None:
                traces[(family, law, *case)] = trace
    _disturbance_costs(runs)
    report = {
        "settings": {
            "plant": f"Quanser rotary flexible joint ({rig} rig), physical model; 4096-count encoders; "
            "100/100 Hz velocity filter",
            "rig": rig,
            "sample_time_s": TS,
            "duration_s": DURATION,
            "set_point": f"square wave +/-{math.degrees(AMPLITUDE):g} deg ({AMPLITUDE:.4f} rad), period {PERIOD:g} s; "
            f"ramp at {RAMP_RATE:.4f} rad/s",
            "voltage_limit_v": 10.0,
            "poles": list(design.poles),
            "families": {
                "matched": "the sliding-mode laws follow a unit-DC reference model with the state feedback's poles",
                "shipped": "the sliding-mode laws follow the shipped unit_dc reference model "
                "(dominant poles near -2 rad/s)",
            },
            "sliding_mode": "k = 5 1/s, tau = 10 ms, back-calculation anti-wind-up; smc_bl: eta = 4 V, phi = 0.04 V s",
            "state_feedback_gain": list(design.K),
            "state_feedback_i_gain": [*design.K_i, design.Ki],
            "disturbance": "2 sin(t) V at the input, or none",
            "uncertainty": "true plant's phase-variable last row and b4 scaled by 1 + uncertainty",
            "errors": "true tip angle minus the set-point; target: minus the law's own target",
            "settling_band": SETTLING_BAND,
        },
        "runs": runs,
    }
    out.mkdir(parents=True, exist_ok=True)
    if ros:
        node_laws = [law for law in laws if law in LAWS]
        report["ros"] = [
            _through_the_nodes(law, out / f"ros_{law}", traces[("shipped", law, "square", 0.4, True, 0)], quiet)
            for law in node_laws
        ]
    (out / "compare.json").write_text(json.dumps(report, indent=2) + "\n")
    if plots:
        _draw(
            [
                (_trajectories, (traces, out / "compare_trajectories.png", laws)),
                (_bars, (runs, out / "compare_rms.png", laws)),
            ]
        )
    return report


def _draw(figures: list[tuple[Any, tuple[Any, ...]]]) -> None:
    """Each figure in a forked process of its own where there are two cores (they take longer than
    the runs), else here; a figure that fails is an error here too."""
    import multiprocessing
    import os

    if (os.cpu_count() or 1) < 2 or "fork" not in multiprocessing.get_all_start_methods():
        for fn, args in figures:
            fn(*args)
        return
    ctx = multiprocessing.get_context("fork")
    procs = [ctx.Process(target=fn, args=args) for fn, args in figures]
    for proc in procs:
        proc.start()
    for proc, (_, args) in zip(procs, figures):
        proc.join()
        if proc.exitcode != 0:
            msg = f"drawing {args[1]} failed (exit code {proc.exitcode})"
            raise RunError(msg)


def _one(design: _Design, task: tuple[str, str, str, float, bool, int]) -> tuple[dict[str, Any], dict | None]:
    """One run's figures of merit, and its trajectories where a figure draws them (40 %, no delay)."""
    family, law, sp, unc, dist, delay = task
    tr = simulate_sampled(design.scenario(law, family, unc, dist, delay, sp), record="tip").trajectories
    t, y, u = np.asarray(tr["t"]), np.asarray(tr["y"]), np.asarray(tr["u"])
    r = set_point_command(sp).samples(len(t), TS)
    target = np.asarray(tr["y_m"]) if law in SLIDING else design.nominal_response(law, r)
    row = _metrics(t, y, u, r, step=sp == "square", target=target)
    keep = unc == UNCERTAINTIES[-1] and delay == 0
    return row, ({"t": t, "y": y, "u": u, "r": r, "target": target} if keep else None)


def _map(fn: Any, items: list[Any]) -> list[Any]:
    """``fn`` over ``items`` on both cores where there are two (forked workers: the package is
    imported already), else here. The runs are independent, so the order of work changes nothing."""
    import multiprocessing
    import os

    workers = min(2, os.cpu_count() or 1)
    if workers < 2 or "fork" not in multiprocessing.get_all_start_methods():
        return [fn(x) for x in items]
    from concurrent.futures import ProcessPoolExecutor

    ctx = multiprocessing.get_context("fork")
    with ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
        return list(pool.map(fn, items, chunksize=max(1, len(items) // (4 * workers))))


def _disturbance_costs(runs: list[dict[str, Any]]) -> None:
    """On each run with the disturbance: its RMS minus the same run's without it (None without)."""
    key = ("family", "set_point", "law", "uncertainty", "delay_samples")
    off = {tuple(r[k] for k in key): r["rms_error_rad"] for r in runs if not r["disturbance"]}
    for r in runs:
        r["disturbance_cost_rad"] = r["rms_error_rad"] - off[tuple(r[k] for k in key)] if r["disturbance"] else None


def _through_the_nodes(law: str, out: Path, offline: dict[str, np.ndarray], quiet: bool) -> dict[str, Any]:
    """One closed loop of ``law`` through the nodes, its metrics from the bag, and the offline tip beside it."""
    from flexjoint_ros.app.cli import main
    from flexjoint_ros.app.report import S_ALPHA, S_THETA, S_V, load_run

    argv = ["run", "--law", law, "--rtf", "0", "--duration", f"{DURATION:g}", "--reference", "unit_dc"]
    argv += ["--command", "square", "--amplitude", repr(AMPLITUDE), "--period", f"{PERIOD:g}", "--out", str(out)]
    argv += ["--force", "--no-plots"] + (["--quiet"] if quiet else [])
    if main(argv) != 0:
        msg = f"the run of law {law} through the nodes failed: see {out / 'logs'}"
        raise RunError(msg)
    run = load_run(out / "bag")
    assert run.state is not None  # the shipped plant publishes its true state
    n = min(len(run.state), len(offline["y"]))
    y, u = run.state[:n, S_THETA] + run.state[:n, S_ALPHA], run.state[:n, S_V]
    t = np.arange(n) * TS
    r = Command("square", AMPLITUDE, PERIOD).samples(n, TS)
    return {
        "law": law,
        "samples": int(n),
        "max_abs_tip_difference_to_offline_rad": float(np.max(np.abs(y - offline["y"][:n]))),
        **_metrics(t, y, u, r),
    }


def format_ros(report: dict[str, Any]) -> str:
    """The runs through the nodes beside their offline twins."""
    lines = [f"{'through the nodes':<22} {'RMS e':>7} {'max|e|':>7} {'max|u|':>6} {'at lim':>6}   tip vs offline"]
    for r in report.get("ros", []):
        lines.append(
            f"{LAW_NAMES[r['law']]:<22} {r['rms_error_rad']:>7.4f} {r['max_abs_error_rad']:>7.4f} "
            f"{r['max_abs_voltage_v']:>6.2f} {r['time_at_limit_s']:>6.3f}   "
            f"{r['max_abs_tip_difference_to_offline_rad']:.1e} rad over {r['samples']} samples"
        )
    return "\n".join(lines)


def _worst(rows: list[dict[str, Any]], key: str) -> float | None:
    vals = [r[key] for r in rows if r[key] is not None]
    return max(vals) if vals else None


def format_table(report: dict[str, Any], family: str = "matched") -> str:
    """One family's table: a row per law, set-point, disturbance and delay, over the three
    uncertainties: the worst of each figure, and the spread of the RMS error (max - min)."""
    head = (
        f"{'set-point':<9} {'law':<23} {'dist':>4} {'delay':>5} {'RMS e':>7} {'spread':>6} {'RMS to':>7} "
        f"{'cost':>7} {'max|u|':>6} {'at lim':>6} {'overshoot':>9} {'settling':>8}"
    )
    units = (
        f"{'':<9} {'':<23} {'':>4} {'':>5} {'rad':>7} {'rad':>6} {'target':>7} {'of d':>7} {'V':>6} {'s':>6} "
        f"{'%':>9} {'s':>8}"
    )
    lines = [head, units]
    runs = [r for r in report["runs"] if r["family"] == family]
    groups: dict[tuple[str, str, bool, int], list[dict[str, Any]]] = {}
    for r in runs:
        groups.setdefault((r["set_point"], r["law"], r["disturbance"], r["delay_samples"]), []).append(r)
    for (sp, law, dist, delay), rows in groups.items():
        rms = [r["rms_error_rad"] for r in rows]
        cost = _worst(rows, "disturbance_cost_rad")
        if sp == "ramp":  # no step to overshoot or settle after
            overshoot = settling = "-"
        else:
            overshoot = f"{_worst(rows, 'overshoot_pct'):.1f}"
            never = any(r["settling_time_s"] is None for r in rows)
            settling = "never" if never else f"{_worst(rows, 'settling_time_s'):.3f}"
        lines.append(
            f"{sp:<9} {LAW_NAMES[law]:<23} {'on' if dist else 'off':>4} {delay:>5d} {max(rms):>7.4f} "
            f"{max(rms) - min(rms):>6.4f} {_worst(rows, 'target_rms_error_rad'):>7.4f} "
            f"{'-' if cost is None else f'{cost:+.4f}':>7} {_worst(rows, 'max_abs_voltage_v'):>6.2f} "
            f"{_worst(rows, 'time_at_limit_s'):>6.3f} {overshoot:>9} {settling:>8}"
        )
    return "\n".join(lines)


def format_tables(report: dict[str, Any]) -> str:
    """The matched family's table, then the shipped model's."""
    s = report["settings"]
    poles = ", ".join(f"{v:g}" for v in s["poles"])
    out = []
    for family in FAMILIES:
        what = s["families"][family]
        out.append(f"{family}: {what} [{poles}]" if family == "matched" else f"{family}: {what}")
        out.append(format_table(report, family))
    note = (
        "each row: the worst of 0/20/40 % uncertainty; spread: max - min of the RMS over them; RMS to target: "
        "of the tip to the law's own target; cost of d: RMS with the disturbance minus without"
    )
    return "\n\n".join(out) + "\n" + note


def _trajectories(traces: dict, path: Path, laws: Sequence[str]) -> None:
    """At 40 % uncertainty, no delay: each law's tip beside its own target (dashed), and its voltage.
    A law that runs away is clipped at the axis and named in the panel's note."""
    from flexjoint_ros.app.figures import envelope  # a chattering voltage by its min/max envelope

    plt = pyplot()

    cases = [
        ("matched", "square", True),
        ("matched", "square", False),
        ("shipped", "square", True),
        ("matched", "ramp", True),
    ]
    # fixed margins: the constrained layout measured every tick label and took 0.9 s of the 1.8
    fig, axes = plt.subplots(len(cases), 2, figsize=(13, 2.9 * len(cases)))
    fig.subplots_adjust(left=0.06, right=0.99, top=0.97, bottom=0.05, wspace=0.15, hspace=0.35)
    colors = {law: f"C{i}" for i, law in enumerate(COMPARE_LAWS)}
    for row, (family, sp, dist) in zip(axes, cases):
        lo = hi = 0.0
        for law in laws:
            tr = traces[(family, law, sp, 0.4, dist, 0)]
            lo, hi = min(lo, float(np.min(tr["r"]))), max(hi, float(np.max(tr["r"])))
        pad = 0.6 * (hi - lo)
        ylo, yhi = np.degrees(lo - pad), np.degrees(hi + pad)
        away = []
        for law in laws:
            tr = traces[(family, law, sp, 0.4, dist, 0)]
            y = np.degrees(tr["y"])
            if np.max(y) > yhi or np.min(y) < ylo:
                away.append(f"{LAW_NAMES[law]} (to {np.max(np.abs(y)):.0f} deg)")
            t = tr["t"][::4]  # the tip and its target are smooth: every 4th of 8000 samples is 2000 a panel
            row[0].plot(t, np.clip(y, ylo, yhi)[::4], lw=1.0, color=colors[law], label=LAW_NAMES[law])
            row[0].plot(t, np.degrees(tr["target"])[::4], lw=0.8, ls="--", color=colors[law])
            row[1].plot(*envelope(tr["t"], tr["u"]), lw=0.6, alpha=0.6, color=colors[law], label=LAW_NAMES[law])
        row[0].plot(tr["t"][::4], np.degrees(tr["r"])[::4], "k:", lw=0.8, label="set-point")
        row[0].set_ylim(ylo, yhi)
        if away:
            row[0].text(0.01, 0.03, "off the axis: " + ", ".join(away), transform=row[0].transAxes, fontsize=7)
        what = f"{family} family, {sp}, disturbance {'2 sin t' if dist else 'off'}, 40 % uncertainty"
        row[0].set_title(f"tip (solid) and its law's own target (dashed): {what}", fontsize=9)
        row[1].set_title(f"motor voltage: {what}", fontsize=9)
        row[0].set_ylabel("tip angle (deg)")
        row[1].set_ylabel("voltage (V)")
        for lim in (-10.0, 10.0):
            row[1].axhline(lim, color="red", lw=0.6, ls=":")
        row[0].legend(fontsize=7, loc="upper right")
    for ax in axes[-1]:
        ax.set_xlabel("time (s)")
    fig.savefig(path, dpi=80)
    plt.close(fig)


def _bars(runs: list[dict[str, Any]], path: Path, laws: Sequence[str]) -> None:
    """RMS of the tip error per law and uncertainty, the paper's disturbance on, no delay; one panel a family."""
    plt = pyplot()

    fig, axes = plt.subplots(1, 2, figsize=(12, 4.2), sharey=True)
    fig.subplots_adjust(left=0.07, right=0.99, top=0.93, bottom=0.12, wspace=0.05)
    width = 0.8 / len(laws)
    top = max(r["rms_error_rad"] for r in runs if r["set_point"] == "square" and math.isfinite(r["rms_error_rad"]))
    for ax, family in zip(axes, FAMILIES):
        for i, law in enumerate(laws):
            vals = [
                next(
                    r["rms_error_rad"]
                    for r in runs
                    if (r["family"], r["set_point"], r["law"], r["uncertainty"], r["disturbance"], r["delay_samples"])
                    == (family, "square", law, u, True, 0)
                )
                for u in UNCERTAINTIES
            ]
            x = np.arange(len(UNCERTAINTIES)) + (i - (len(laws) - 1) / 2) * width
            ax.bar(x, vals, width, label=LAW_NAMES[law], color=f"C{COMPARE_LAWS.index(law)}")
            for xi, v in zip(x, vals):
                ax.text(xi, v * 1.08, f"{v:.3g}", ha="center", va="bottom", fontsize=6)
        ax.set_xticks(range(len(UNCERTAINTIES)), [f"{u:.0%}" for u in UNCERTAINTIES])
        ax.set_xlabel("plant uncertainty")
        ax.set_yscale("log")
        ax.set_ylim(0.05, top * 12)
        ax.set_title(f"{family} family: ±20° square wave, d = 2 sin t, no delay", fontsize=10)
    axes[0].set_ylabel("RMS of tip - set-point (rad), log scale")
    axes[0].legend(fontsize=7, loc="upper left", ncol=2)
    fig.savefig(path, dpi=80)
    plt.close(fig)
