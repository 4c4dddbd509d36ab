"""A robustness map: ``flexjoint sweep --out DIR``.

RMS tracking error over a grid of k, tau and plant uncertainty, all runs in
one vectorised batch of the sampled loop (the loop the nodes run).
"""

from __future__ import annotations

import itertools
import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from flexjoint_ros.core.command import Command
from flexjoint_ros.core.controller import Gains
from flexjoint_ros.core.filters import DEFAULT_CUTOFFS_HZ
from flexjoint_ros.core.model import PAPER_PLANT, QuanserParams, phase_model, reference_preset
from flexjoint_ros.core.plant import Disturbance
from flexjoint_ros.core.sampled import SampledScenario, simulate_sampled
from flexjoint_ros.errors import ParameterError

__all__ = ["run_sweep"]

DEFAULT_K = (1.0, 2.0, 5.0, 10.0, 20.0)
DEFAULT_TAU = (0.001, 0.002, 0.005, 0.01, 0.02)
DEFAULT_UNCERTAINTY = (0.0, 0.2, 0.4, 0.6)


def run_sweep(
    out: Path,
    *,
    k: Sequence[float] = DEFAULT_K,
    tau: Sequence[float] = DEFAULT_TAU,
    uncertainty: Sequence[float] = DEFAULT_UNCERTAINTY,
    plant: str = "quanser",
    reference: str = "paper",
    sample_time: float = 1e-3,
    duration: float = 10.0,
    voltage_limit: float | None = 10.0,
    counts_per_rev: int | None = 4096,
    cutoffs_hz: tuple[float, float] = DEFAULT_CUTOFFS_HZ,
    show_progress: bool = True,
) -> dict[str, Any]:
    """Run the grid, write ``sweep.json`` and ``sweep.png`` into ``out``."""
    grid = list(itertools.product(k, tau, uncertainty))
    gains = [Gains(kk, tt, sample_time) for kk, tt, _ in grid]  # refuses bad k, tau first
    ref = reference_preset(reference)
    if plant == "quanser":
        params = QuanserParams()
        kw: dict[str, Any] = {"nominal": phase_model(params), "true_params": params}
    elif plant == "paper":
        kw = {"nominal": PAPER_PLANT, "true_phase": PAPER_PLANT}
    else:
        msg = f"unknown plant {plant!r}; choose 'quanser' or 'paper'"
        raise ParameterError(msg)
    scenario = SampledScenario(
        reference=ref,
        gains=gains,
        uncertainty=[u for _, _, u in grid],
        duration=duration,
        voltage_limit=voltage_limit,
        counts_per_rev=counts_per_rev,
        cutoffs_hz=cutoffs_hz,
        disturbance=Disturbance(2.0, 1.0 / (2.0 * math.pi)),
        command=Command(),
        **kw,
    )
    bar = None
    if show_progress:
        from tqdm import tqdm

        bar = tqdm(total=scenario.steps, unit="step", desc=f"sweep ({len(grid)} runs)")
    try:
        res = simulate_sampled(scenario, progress=None if bar is None else bar.update)
    finally:
        if bar is not None:
            bar.close()
    runs = [
        {
            "k": kk,
            "tau": tt,
            "uncertainty": uu,
            "rms_tracking_error": _num(res.rms_tracking_error[i]),
            "max_abs_tracking_error": _num(res.max_abs_tracking_error[i]),
            "max_abs_voltage": _num(res.max_abs_voltage[i]),
            "time_at_limit_s": _num(res.time_at_limit[i]),
        }
        for i, (kk, tt, uu) in enumerate(grid)
    ]
    report = {
        "settings": {
            "plant": plant,
            "reference": reference,
            "sample_time_s": sample_time,
            "duration_s": duration,
            "voltage_limit_v": voltage_limit,
            "counts_per_rev": counts_per_rev,
            "velocity_filter_cutoffs_hz": list(cutoffs_hz) if plant == "quanser" else None,
            "command": "unit step",
            "disturbance": "2 sin(t) V at the input",
            "uncertainty": "true plant's phase-variable last row and b4 scaled by 1 + uncertainty",
        },
        "runs": runs,
    }
    out.mkdir(parents=True, exist_ok=True)
    (out / "sweep.json").write_text(json.dumps(report, indent=2) + "\n")
    _heatmap(report, list(k), list(tau), list(uncertainty), out / "sweep.png")
    return report


def _num(x: float) -> float | None:
    """JSON has no inf/NaN: a diverged run is null."""
    x = float(x)
    return x if math.isfinite(x) else None


def _heatmap(report: dict[str, Any], ks: list[float], taus: list[float], uncs: list[float], path: Path) -> None:
    """One panel per uncertainty: RMS error per (k, tau), a red frame where the command hit the limit."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import LogNorm
    from matplotlib.patches import Rectangle

    runs = {(r["k"], r["tau"], r["uncertainty"]): r for r in report["runs"]}
    fig, axes = plt.subplots(
        1, len(uncs), figsize=(3.2 * len(uncs) + 1.6, 4.4), squeeze=False, sharey=True, layout="constrained"
    )
    vals = [r["rms_tracking_error"] for r in runs.values() if r["rms_tracking_error"]]
    norm = LogNorm(vmin=min(vals), vmax=max(vals)) if vals else None
    cmap = plt.get_cmap("viridis")
    im = None
    for ax, u in zip(axes[0], uncs):
        cells = [[runs[(kk, tt, u)] for kk in ks] for tt in taus]
        grid = np.array([[c["rms_tracking_error"] or np.nan for c in row] for row in cells], dtype=float)
        im = ax.imshow(grid, origin="lower", cmap=cmap, norm=norm, aspect="auto")
        for (i, j), v in np.ndenumerate(grid):
            limit = cells[i][j].get("time_at_limit_s") or 0.0
            if np.isnan(v):
                label, shade = "diverged", 0.0
            else:
                label, shade = f"{v:.2g}", float(norm(v)) if norm is not None else 0.0
            # dark text on the light (yellow) end of viridis, white on the dark end
            colour = "black" if shade > 0.6 else "white"
            if limit > 0:
                label += f"\n{limit:.2g} s lim"
                ax.add_patch(Rectangle((j - 0.5, i - 0.5), 1, 1, fill=False, edgecolor="red", lw=2.0))
            ax.text(j, i, label, ha="center", va="center", fontsize=7, color=colour)
        ax.set_xticks(range(len(ks)), [f"{x:g}" for x in ks])
        ax.set_yticks(range(len(taus)), [f"{x * 1e3:g}" for x in taus])
        ax.set_xlabel("k (1/s)")
        ax.set_title(f"uncertainty {u:.0%}", fontsize=10)
    axes[0, 0].set_ylabel("tau (ms)")
    if im is not None:
        fig.colorbar(im, ax=axes[0].tolist(), label="RMS tracking error (rad)")
    s = report["settings"]
    limit = f"+/-{s['voltage_limit_v']:g} V" if s["voltage_limit_v"] else "no"
    fig.suptitle(
        f"RMS of y - y_m: {s['plant']} plant, Ts = {s['sample_time_s'] * 1e3:g} ms, {s['duration_s']:g} s, "
        f"{limit} limit. Red frame: the command reached the limit (seconds at it in the cell)",
        fontsize=10,
    )
    fig.savefig(path, dpi=90)
    plt.close(fig)
