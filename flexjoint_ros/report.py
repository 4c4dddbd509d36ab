"""``flexjoint plot BAG``: figures and a summary from a recorded run."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from flexjoint_ros.bag import TopicData, read_bag
from flexjoint_ros.errors import BagError

__all__ = ["RunData", "load_run", "plot_run", "summarize"]

INTERNALS = "/controller/internals"
STATE = "/plant/state"
# Column indices of the documented layouts (runtime/controller.py INTERNALS_LABELS, nodes/plant_node.py).
I_STAMP, I_U, I_URAW, I_SIGMA, I_EHAT, I_UEQ, I_UN, I_UM, I_ERR = range(9)
I_Z = slice(9, 13)
I_ZM = slice(13, 17)
N_INTERNALS = 17
S_STAMP, S_T, S_THETA, S_ALPHA, S_THETA_DOT, S_ALPHA_DOT, S_V = range(7)


@dataclass
class RunData:
    path: Path
    topics: dict[str, TopicData]
    internals: np.ndarray  # (N, N_INTERNALS)
    state: np.ndarray | None  # (M, 7)
    gain_events: list[tuple[float, str, float]]  # (stamp s, name, value)
    diagnostics: dict[str, Any] | None


def load_run(path: str | Path) -> RunData:
    path = Path(path)
    topics = read_bag(path)
    if not topics or all(not td.msgs for td in topics.values()):
        msg = f"{path}: the bag has no messages"
        raise BagError(msg)
    td = topics.get(INTERNALS)
    if td is None or not td.msgs:
        have = sorted(t for t, d in topics.items() if d.msgs)
        msg = f"{path}: no {INTERNALS} messages to plot (recorded topics: {have}); record the controller's internals"
        raise BagError(msg)
    # Each message holds one or more steps (rows of N_INTERNALS values).
    flat = [np.asarray(m.data, dtype=np.float64) for m in td.msgs]
    internals = np.concatenate(flat) if flat else np.zeros(0)
    if any(f.size % N_INTERNALS for f in flat) or internals.size == 0:
        msg = f"{path}: {INTERNALS} messages do not have the {N_INTERNALS}-value rows of this package"
        raise BagError(msg)
    internals = internals.reshape(-1, N_INTERNALS)
    state = None
    if STATE in topics and topics[STATE].msgs:
        # one or more samples (rows of 7 values) per message
        flat = [np.asarray(m.data, dtype=np.float64) for m in topics[STATE].msgs]
        state = np.concatenate(flat).reshape(-1, 7) if not any(f.size % 7 for f in flat) else None
    events: list[tuple[float, str, float]] = []
    for ev in topics.get("/parameter_events", TopicData("")).msgs:
        if ev.node.rstrip("/").endswith("controller"):
            for p in ev.changed_parameters:
                if p.name in ("k", "tau"):
                    events.append((ev.stamp.sec + ev.stamp.nanosec * 1e-9, p.name, float(p.value.double_value)))
    diag = None
    if "/plant/diagnostics" in topics and topics["/plant/diagnostics"].msgs:
        try:
            diag = json.loads(topics["/plant/diagnostics"].msgs[-1].data)
        except ValueError:
            diag = None
    return RunData(path, topics, internals, state, events, diag)


def _true_error(run: RunData) -> np.ndarray | None:
    """True tip angle minus y_m, joined on the measurement stamp."""
    if run.state is None:
        return None
    tip = dict(zip(np.round(run.state[:, S_STAMP], 6), run.state[:, S_THETA] + run.state[:, S_ALPHA]))
    keys = np.round(run.internals[:, I_STAMP], 6)
    vals = [tip.get(k) for k in keys]
    idx = [i for i, v in enumerate(vals) if v is not None]
    if len(idx) < 0.5 * len(keys):
        return None
    return np.array([vals[i] for i in idx]) - run.internals[idx, I_ZM][:, 0]


def summarize(run: RunData) -> dict[str, Any]:
    it = run.internals
    true_e = _true_error(run)
    e = true_e if true_e is not None else it[:, I_ERR]
    stamps = it[:, I_STAMP]
    dt = np.diff(stamps)
    ts = float(np.median(dt)) if dt.size else float("nan")
    limit = (run.diagnostics or {}).get("voltage_limit", 10.0)
    applied = run.state[:, S_V] if run.state is not None else np.clip(it[:, I_U], -limit, limit)
    counts = {}
    for topic, td in sorted(run.topics.items()):
        span = td.t[-1] - td.t[0] if len(td.t) > 1 else 0.0
        counts[topic] = {"messages": len(td.msgs), "rate_hz": (len(td.msgs) - 1) / span if span > 0 else None}
    return {
        "bag": str(run.path),
        "control_steps": int(it.shape[0]),
        "duration_s": float(stamps[-1] - stamps[0]) if stamps.size > 1 else 0.0,
        "rms_tracking_error": float(np.sqrt(np.mean(e**2))),
        "max_abs_tracking_error": float(np.max(np.abs(e))),
        "tracking_error_source": "true tip angle (plant/state)" if true_e is not None else "measured tip angle",
        "max_abs_voltage": float(np.max(np.abs(it[:, I_U]))),
        "max_abs_demand": float(np.max(np.abs(it[:, I_URAW]))),
        "time_at_voltage_limit_s": float(np.count_nonzero(np.abs(applied) >= limit * (1 - 1e-9)) * ts),
        "voltage_limit": limit,
        "gain_changes": [{"stamp": s, "name": n, "value": v} for s, n, v in run.gain_events],
        "topics": counts,
        "plant": run.diagnostics,
    }


def format_summary(s: dict[str, Any]) -> str:
    lines = [
        f"bag: {s['bag']}",
        f"  control steps      {s['control_steps']} over {s['duration_s']:.3f} s",
        f"  RMS tracking error {s['rms_tracking_error']:.4g} rad ({s['tracking_error_source']})",
        f"  max |e|            {s['max_abs_tracking_error']:.4g} rad",
        f"  max |u|            {s['max_abs_voltage']:.4g} V commanded ({s['max_abs_demand']:.4g} V asked by the law)",
        f"  at the limit       {s['time_at_voltage_limit_s']:.3f} s (+/-{s['voltage_limit']:g} V)",
    ]
    for g in s["gain_changes"]:
        lines.append(f"  set {g['name']} = {g['value']:g} at stamp {g['stamp']:.3f}")
    lines.append("  topic                                  messages    rate (Hz)")
    for t, c in s["topics"].items():
        rate = f"{c['rate_hz']:.1f}" if c["rate_hz"] is not None else "-"
        lines.append(f"  {t:<38} {c['messages']:>8}  {rate:>11}")
    return "\n".join(lines)


def plot_run(run: RunData, out: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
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
    ax.set_ylabel("rad")
    ax.legend(loc="best", fontsize=8)
    mark(ax)
    axes[1].plot(t, it[:, I_ERR], lw=0.8)
    axes[1].set_ylabel("$y - y_m$ (rad)")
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

    from flexjoint_ros.model import QuanserParams, phase_model

    summary = summarize(run)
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
