"""``flexjoint montecarlo``: N closed loops of the rig with its parameters drawn from a spec.

Each run is the sampled loop the nodes run (law, limit, velocity filter,
encoders, delay), summarised per run; the table (``runs.csv``), the overall
summary (``summary.json``: quantiles, the worst runs with their parameters,
the fraction that met the bound) and the figures (histograms; the worst runs
simulated again with their trajectories) go into ``--out``.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
import time
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from flexjoint_ros.app.agg import pyplot
from flexjoint_ros.app.cluster import (
    Execution,
    add_cluster_options,
    estimate,
    execution_from_args,
    format_estimate,
    run_study,
    since_process_start,
    started_workers,
)
from flexjoint_ros.core.montecarlo import METRICS, MonteCarloStudy
from flexjoint_ros.errors import ConfigError, ParameterError
from flexjoint_ros.parameters.files import read_yaml_file

FloatArray = NDArray[np.float64]

__all__ = ["FILES", "add_montecarlo_parser", "default_spec_file", "json_number", "load_spec", "run_montecarlo"]

FILES = ("runs.csv", "summary.json", "montecarlo_histograms.png", "montecarlo_worst.png")
QUANTILES = (0.0, 0.01, 0.05, 0.25, 0.5, 0.75, 0.95, 0.99, 1.0)
UNITS = {
    "rms_tracking_error": "rad",
    "max_abs_tracking_error": "rad",
    "final_max_abs_tracking_error": "rad",
    "max_abs_voltage": "V",
    "time_at_limit_s": "s",
}


def default_spec_file() -> Path:
    from flexjoint_ros.app.runplan import shipped_file

    return shipped_file("montecarlo.yaml", hint="--spec")


def load_spec(path: Path) -> dict[str, Any]:
    doc = read_yaml_file(path, what="Monte Carlo spec")
    if not isinstance(doc, dict):
        msg = f"{path}: a Monte Carlo spec is a mapping (runs, seed, parameters, loop), got {type(doc).__name__}"
        raise ConfigError(msg)
    return doc


def write_table(path: Path, table: dict[str, FloatArray]) -> None:
    """One row per run; numbers as repr (they read back to the same float)."""
    names = list(table)
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(names)
        cols = [table[n] for n in names]
        for i in range(len(cols[0])):
            w.writerow(
                [int(c[i]) if n in ("run", "delay_steps", "stable") else repr(float(c[i])) for n, c in zip(names, cols)]
            )


def json_number(x: float) -> float | None:
    """JSON has no inf/NaN: a diverged run's figure is null."""
    x = float(x)
    return x if math.isfinite(x) else None


def summarize(
    table: dict[str, FloatArray], study: MonteCarloStudy, *, bound: float, bound_metric: str, worst: int
) -> dict[str, Any]:
    metric = table[bound_metric]
    order = np.argsort(np.where(np.isfinite(metric), metric, np.inf), kind="stable")[::-1]
    names = study.parameter_names
    worst_runs = [
        {
            "run": int(i),
            "parameters": {n: float(table[n][i]) for n in names},
            "metrics": {m: json_number(table[m][i]) for m in METRICS},
        }
        for i in order[:worst]
    ]
    quantiles = {
        m: {
            f"{q:g}": json_number(float(np.quantile(np.where(np.isfinite(table[m]), table[m], np.inf), q)))
            for q in QUANTILES
        }
        for m in METRICS
        if m != "stable"
    }
    met = np.isfinite(metric) & (metric <= bound)
    return {
        "runs": study.runs,
        "seed": study.seed,
        "parameters": {s.name: s.describe() for s in study.spreads},
        "loop": {k: (asdict(v) if hasattr(v, "__dataclass_fields__") else v) for k, v in vars(study.loop).items()},
        "units": UNITS,
        "quantiles": quantiles,
        "stable_fraction": float(np.mean(table["stable"])),
        "bound": {
            "metric": bound_metric,
            "at_most": bound,
            "fraction_met": float(np.mean(met)),
            "runs_met": int(met.sum()),
        },
        "worst": worst_runs,
    }


def run_montecarlo(
    out: Path,
    study: MonteCarloStudy,
    execution: Execution,
    *,
    bound: float = 0.05,
    bound_metric: str = "rms_tracking_error",
    worst: int = 5,
    plots: bool = True,
    progress: bool = True,
    log: Any = print,
    on_start: Any = None,
) -> dict[str, Any]:
    """Run the study, write the table, the summary and the figures into ``out``. ``on_start(workers,
    chunk)`` is called once the workers are up, before the first run."""
    if bound_metric not in UNITS:
        msg = f"--bound-metric must be one of {sorted(UNITS)}, got {bound_metric!r}"
        raise ParameterError(msg)
    if not math.isfinite(bound) or bound < 0:
        msg = f"--bound must be a finite number >= 0, got {bound!r}"
        raise ParameterError(msg)
    t0 = time.perf_counter()

    def started(workers: int, chunk: int) -> None:
        if on_start is not None:
            on_start(workers, chunk)
        log(f"running {study.runs} runs {execution.describe(workers)}, chunks of {chunk}")

    table = run_study(study, execution, progress=progress, desc="montecarlo", on_start=started)
    wall = time.perf_counter() - t0
    out.mkdir(parents=True, exist_ok=True)
    write_table(out / "runs.csv", table)
    summary = summarize(table, study, bound=bound, bound_metric=bound_metric, worst=worst)
    summary["wall_time_s"] = wall
    summary["execution"] = asdict(execution)
    if plots:
        _figures(out, table, study, summary)
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary


def _figures(out: Path, table: dict[str, FloatArray], study: MonteCarloStudy, summary: dict[str, Any]) -> None:
    plt = pyplot()

    shown = [m for m in METRICS if m != "stable"]
    fig, axes = plt.subplots(1, len(shown), figsize=(3.4 * len(shown), 3.6), layout="constrained")
    for ax, m in zip(axes, shown):
        v = table[m][np.isfinite(table[m])]
        ax.hist(v, bins=min(60, max(5, int(math.sqrt(len(v)) + 1))), color="tab:blue")
        ax.set_xlabel(f"{m.replace('_', ' ')} ({UNITS[m]})", fontsize=8)
        ax.set_ylabel("runs")
        if m == summary["bound"]["metric"]:
            ax.axvline(summary["bound"]["at_most"], color="red", lw=1.2, label="bound")
            ax.legend(fontsize=8)
    b = summary["bound"]
    fig.suptitle(
        f"{study.runs} runs, seed {study.seed}: {b['fraction_met']:.1%} with {b['metric']} <= {b['at_most']:g}; "
        f"{summary['stable_fraction']:.1%} stable",
        fontsize=10,
    )
    fig.savefig(out / "montecarlo_histograms.png", dpi=90)
    plt.close(fig)

    idx = [w["run"] for w in summary["worst"]]
    if not idx:
        return
    _, res = study.rerun(idx)
    tr = res.trajectories
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(9, 6), sharex=True, layout="constrained")
    t = tr["t"]
    ax1.plot(t, tr["y_m"][:, 0], color="black", lw=1.0, label="reference y_m")
    for j, i in enumerate(idx):
        ax1.plot(t, tr["y"][:, j], lw=0.8, label=f"run {i}")
        ax2.plot(t, tr["u"][:, j], lw=0.6)
    ax1.set_ylabel("tip angle (rad)")
    ax1.legend(fontsize=7, ncol=3)
    ax2.set_ylabel("applied voltage (V)")
    ax2.set_xlabel("time (s)")
    fig.suptitle(f"The {len(idx)} worst runs by {summary['bound']['metric']}, simulated again", fontsize=10)
    fig.savefig(out / "montecarlo_worst.png", dpi=90)
    plt.close(fig)


def _draw_cost() -> float:
    """Seconds to draw one of the study's figures here: a two-panel figure of a dozen envelopes,
    rendered and thrown away (matplotlib's import counted, as the real figures pay it)."""
    t0 = time.perf_counter()
    plt = pyplot()

    x = np.linspace(0.0, 10.0, 2000)
    fig, axes = plt.subplots(2, 1, figsize=(9, 6), sharex=True, layout="constrained")
    for k in range(12):
        for ax in axes:
            ax.plot(x, np.sin(x + k), lw=0.8, label=f"run {k}")
    axes[0].legend(fontsize=7, ncol=3)
    axes[1].set_xlabel("time (s)")
    fig.canvas.draw()
    plt.close(fig)
    return time.perf_counter() - t0


def _cmd(args: argparse.Namespace) -> int:
    from flexjoint_ros.app import outdir

    spec_path = args.spec if args.spec is not None else default_spec_file()
    overrides = {
        k: v for k, v in (("runs", args.runs), ("seed", args.seed), ("duration", args.duration)) if v is not None
    }
    study = MonteCarloStudy.from_spec(load_spec(spec_path), **overrides)
    execution = execution_from_args(args)
    if not args.dry_run:
        outdir.check(args.out, FILES, force=args.force, command="montecarlo")  # refused before the work
    print(f"flexjoint montecarlo: {spec_path}, {study.runs} runs of {study.loop.duration:g} s, seed {study.seed}")
    worst = 0 if args.no_plots else min(args.worst, study.runs)

    def say_estimate(workers: int, chunk: int) -> None:
        short = replace(study, loop=replace(study.loop, duration=min(study.loop.duration, 1.0)))
        est = estimate(
            study,
            calibrate=short,
            duration_ratio=study.loop.duration / short.loop.duration,
            workers=max(1, workers),
            chunk=chunk,
            after_runs=worst,
        )
        rest = est["after_seconds"] + (0.0 if args.no_plots else 2 * _draw_cost())
        where = execution.describe(max(1, workers))
        print(format_estimate(est, where, elapsed=since_process_start(), rest=rest), flush=True)

    if args.dry_run:
        with started_workers(execution) as workers:  # the cluster's start is part of the estimate
            say_estimate(workers, execution.chunk_for(study.runs, max(1, workers)))
        return 0
    outdir.claim(args.out, FILES, force=args.force, command="montecarlo")
    s = run_montecarlo(
        args.out,
        study,
        execution,
        bound=args.bound,
        bound_metric=args.bound_metric,
        worst=args.worst,
        plots=not args.no_plots,
        progress=not args.quiet,
        on_start=say_estimate,
    )
    q = s["quantiles"]["rms_tracking_error"]
    b = s["bound"]
    print(
        f"{s['runs']} runs in {s['wall_time_s']:.1f} s; RMS tracking error median {q['0.5']:.4g} rad, "
        f"95 % {q['0.95']:.4g}, worst {q['1']:.4g}; stable {s['stable_fraction']:.1%}; "
        f"{b['metric']} <= {b['at_most']:g}: {b['fraction_met']:.1%}"
    )
    for w in s["worst"][:3]:
        params = ", ".join(f"{k}={v:.4g}" for k, v in w["parameters"].items())
        print(f"  worst: run {w['run']}: {w['metrics'][b['metric']]:.4g} {UNITS[b['metric']]} at {params}")
    print(f"wrote {args.out / 'runs.csv'}, {args.out / 'summary.json'}" + ("" if args.no_plots else " and two figures"))
    return 0


def add_montecarlo_parser(sub: Any) -> None:
    from flexjoint_ros.app.cli import FORCE_HELP

    sm = sub.add_parser(
        "montecarlo",
        help="N runs with the rig's parameters drawn from a spec (seeded), on Dask or in this process",
    )
    sm.add_argument("--spec", type=Path, default=None, help="the spec (default: the package's config/montecarlo.yaml)")
    sm.add_argument("--runs", type=int, default=None, help="number of runs (default: the spec's)")
    sm.add_argument("--seed", type=int, default=None, help="random seed (default: the spec's)")
    sm.add_argument("--duration", type=float, default=None, help="seconds per run (default: the spec's)")
    sm.add_argument("--out", type=Path, default=Path("out/montecarlo"), help="output folder (default: out/montecarlo)")
    sm.add_argument(
        "--bound", type=float, default=0.05, help="the bound the summary counts runs against (default 0.05)"
    )
    sm.add_argument(
        "--bound-metric", default="rms_tracking_error", choices=sorted(UNITS), help="the metric --bound applies to"
    )
    sm.add_argument("--worst", type=int, default=5, help="worst runs listed and plotted (default 5)")
    add_cluster_options(sm)
    sm.add_argument("--dry-run", action="store_true", help="print the estimated time and stop")
    sm.add_argument("--no-plots", action="store_true", help="no figures")
    sm.add_argument("--quiet", action="store_true", help="no progress bar")
    sm.add_argument("--force", action="store_true", help=FORCE_HELP)
    sm.set_defaults(func=_cmd)


if __name__ == "__main__":  # pragma: no cover
    from flexjoint_ros.app.cli import main

    sys.exit(main(["montecarlo", *sys.argv[1:]]))
