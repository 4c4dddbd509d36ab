"""The figures of a recorded run (matplotlib): tracking, phase states, control."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from flexjoint_ros.app.report import (
    I_EHAT,
    I_ERR,
    I_SIGMA,
    I_STAMP,
    I_U,
    I_UM,
    I_URAW,
    I_Z,
    I_ZM,
    S_ALPHA,
    S_STAMP,
    S_THETA,
    S_V,
    RunData,
    summarize,
)

__all__ = ["FIGURES", "plot_run"]

#: The files plot_run writes.
FIGURES = ("tracking.png", "states.png", "control.png")


def plot_run(run: RunData, out: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    summary = summarize(run)
    it = run.internals
    t0 = it[0, I_STAMP]
    t = it[:, I_STAMP] - t0
    events = [(s - t0, n, v) for s, n, v in run.gain_events]

    def mark(ax):
        for s, n, v in events:
            ax.axvline(s, color="r", lw=0.8, ls=":")
            ax.annotate(
                f"{n}={v:g}", (s, 1.0), xycoords=("data", "axes fraction"), fontsize=7, color="r", va="top", rotation=90
            )

    paths = []
    fig, axes = plt.subplots(2, 1, figsize=(10, 6), sharex=True)
    ax = axes[0]
    ax.plot(t, it[:, I_Z][:, 0], label="tip angle y (encoders)")
    if run.state is not None:
        ax.plot(
            run.state[:, S_STAMP] - t0,
            run.state[:, S_THETA] + run.state[:, S_ALPHA],
            lw=0.8,
            label="tip angle y (true)",
        )
    ax.plot(t, it[:, I_ZM][:, 0], "--", label="reference model $y_m$")
    past = ""
    if (run.controller or {}).get("reference_model") == "unit_dc":  # u_m is then a tip angle
        ax.step(t, it[:, I_UM], where="post", color="k", lw=0.8, ls=":", label="set-point $u_m$")
        rad, frac = summary["tip_past_set_point_rad"], summary["tip_past_set_point_fraction"]
        if rad is not None:  # the summary's figure (a true state joined on the stamps)
            past = f"; the true tip went {rad:.3g} rad past the set-point at most ({frac:.0%} of the step)"
        ax.set_title(f"tip angle{past}", fontsize=9)
    ax.set_ylabel("rad")
    ax.legend(loc="best", fontsize=8)
    mark(ax)
    axes[1].plot(t, it[:, I_ERR], lw=0.8)
    axes[1].set_ylabel("$y - y_m$ (rad), y measured")
    axes[1].set_xlabel("t (s)")
    mark(axes[1])
    for a in axes:
        a.grid(True, alpha=0.3)
    fig.suptitle(f"Tracking: {run.path.parent.name if run.path.name == 'bag' else run.path.name}")
    fig.tight_layout()
    paths.append(out / "tracking.png")
    fig.savefig(paths[-1], dpi=90)
    plt.close(fig)

    fig, axes = plt.subplots(2, 2, figsize=(11, 7), sharex=True)
    labels = ["$z_1 = y$ (rad)", "$z_2$ (rad/s)", "$z_3$ (rad/s$^2$)", "$z_4$ (rad/s$^3$)"]
    for i, ax in enumerate(axes.flat):
        ax.plot(t, it[:, I_Z][:, i], lw=0.8, label="plant (estimated)")
        ax.plot(t, it[:, I_ZM][:, i], "--", label="model")
        ax.set_ylabel(labels[i])
        ax.grid(True, alpha=0.3)
        mark(ax)
    axes[0, 0].legend(fontsize=8)
    for ax in axes[1]:
        ax.set_xlabel("t (s)")
    fig.suptitle("Phase-variable states")
    fig.tight_layout()
    paths.append(out / "states.png")
    fig.savefig(paths[-1], dpi=90)
    plt.close(fig)

    from flexjoint_ros.core.model import QuanserParams, phase_model

    limit = summary["voltage_limit"]
    fig, axes = plt.subplots(3, 1, figsize=(10, 8), sharex=True)
    if np.any(it[:, I_URAW] != it[:, I_U]):
        axes[0].plot(t, it[:, I_URAW], lw=0.6, color="0.6", label="asked by the law (before the limit)")
    axes[0].plot(t, it[:, I_U], lw=0.8, label="commanded")
    if run.state is not None:
        axes[0].plot(run.state[:, S_STAMP] - t0, run.state[:, S_V], lw=0.8, label="applied (plant)")
    for sgn in (1, -1):
        axes[0].axhline(sgn * limit, color="r", ls=":", lw=1, label="limit" if sgn > 0 else None)
    axes[0].set_ylabel("u (V)")
    axes[0].set_title(
        f"voltage: max |u| {summary['max_abs_voltage']:.3g} V, at the +/-{limit:g} V limit "
        f"{summary['time_at_voltage_limit_s']:.3f} s",
        fontsize=9,
    )
    axes[0].legend(fontsize=8, loc="upper right")
    # sigma = b'z + zeta carries a factor b4: sigma/b4 is in rad/s^3, a phase-variable rate
    b4 = phase_model(QuanserParams()).b4
    axes[1].plot(t, it[:, I_SIGMA] / b4, lw=0.8)
    axes[1].set_ylabel(r"$\sigma / b_4$ (rad/s$^3$)")
    axes[2].plot(t, it[:, I_EHAT], lw=0.8)
    axes[2].set_ylabel(r"$\hat e$ (V)")
    axes[2].set_xlabel("t (s)")
    for ax in axes:
        ax.grid(True, alpha=0.3)
        mark(ax)
    fig.suptitle("Control voltage, sliding variable and UDE estimate")
    fig.tight_layout()
    paths.append(out / "control.png")
    fig.savefig(paths[-1], dpi=90)
    plt.close(fig)
    return paths
