"""A robustness map: ``flexjoint sweep --out DIR``.

RMS tracking error over a grid of k, tau and plant uncertainty: the grid's
runs go out in chunks of vectorised batches of the sampled loop (the loop the
nodes run), to local Dask workers by default, a scheduler's, or this process
(``--workers 0``), with the same result to the bit whichever.
"""

from __future__ import annotations

import json
import textwrap
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from flexjoint_ros.app.agg import pyplot
from flexjoint_ros.app.cluster import Execution, run_study
from flexjoint_ros.app.montecarlo import json_number, write_table
from flexjoint_ros.core.filters import DEFAULT_CUTOFFS_HZ
from flexjoint_ros.core.montecarlo import SweepStudy

__all__ = ["FILES", "run_sweep"]

FILES = ("sweep.json", "sweep.csv", "sweep.png")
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
    execution: Execution | None = None,
) -> dict[str, Any]:
    """Run the grid, write ``sweep.json``, ``sweep.csv`` and ``sweep.png`` into ``out``.

    ``execution`` says where (default: in this process)."""
    study = SweepStudy(
        k=tuple(k),
        tau=tuple(tau),
        uncertainty=tuple(uncertainty),
        plant=plant,
        reference=reference,
        sample_time=sample_time,
        duration=duration,
        voltage_limit=voltage_limit,
        counts_per_rev=counts_per_rev,
        cutoffs_hz=cutoffs_hz,
    )  # refuses bad k, tau, plant, reference before any work
    table = run_study(
        study, execution or Execution(workers=0), progress=show_progress, desc=f"sweep ({study.runs} runs)"
    )
    runs = [
        {
            "k": kk,
            "tau": tt,
            "uncertainty": uu,
            "rms_tracking_error": json_number(table["rms_tracking_error"][i]),
            "max_abs_tracking_error": json_number(table["max_abs_tracking_error"][i]),
            "max_abs_voltage": json_number(table["max_abs_voltage"][i]),
            "time_at_limit_s": json_number(table["time_at_limit_s"][i]),
        }
        for i, (kk, tt, uu) in enumerate(study.grid)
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
    write_table(out / "sweep.csv", table)
    _heatmap(report, list(k), list(tau), list(uncertainty), out / "sweep.png")
    return report


def _heatmap(report: dict[str, Any], ks: list[float], taus: list[float], uncs: list[float], path: Path) -> None:
    """One panel per uncertainty: RMS error per (k, tau), a red frame where the command hit the limit."""
    plt = pyplot()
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
    title = (
        f"RMS of y - y_m: {s['plant']} plant, {s.get('reference', 'paper')} reference model, "
        f"Ts = {s['sample_time_s'] * 1e3:g} ms, {s['duration_s']:g} s, {limit} limit. "
        "Red frame: the command reached the limit (seconds at it in the cell)"
    )
    # wrapped to the canvas (about 12 characters an inch at this size): a one-panel map is narrow
    width = fig.get_size_inches()[0]
    fig.suptitle(textwrap.fill(title, width=max(30, int(width * 12))), fontsize=10)
    fig.savefig(path, dpi=90)
    plt.close(fig)
