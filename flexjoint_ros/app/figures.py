"""The figures of a recorded run (matplotlib): tracking, phase states, control."""

from __future__ import annotations

import contextlib
import os
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from flexjoint_ros.app.agg import pyplot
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
    join_on_stamps,
    summarize,
    true_tip,
)

__all__ = ["FIGURES", "FigureWorkers", "envelope", "plot_control", "plot_run", "plot_states", "plot_tracking"]

#: The files plot_run writes.
FIGURES = ("tracking.png", "states.png", "control.png")


#: Points per drawn line: about what a figure 10 inches wide at 90 dpi shows, twice over. A
#: longer line is drawn as its envelope (:func:`envelope`), which a screen cannot tell apart.
POINTS = 2000

#: Fixed margins, not a layout engine: constrained layout measured every text of a figure once
#: more before drawing it, 40 % of the figures' time; these fit the texts the figures hold
#: (test_figures.py reviews that every text stays on the canvas).
MARGINS = {"left": 0.08, "right": 0.98, "bottom": 0.07, "top": 0.9, "hspace": 0.28}

#: Where a panel's title sits (axes fraction), given: where matplotlib places it itself, it measures
#: every tick label of the panel at each draw to keep the title clear of them, a fifth of the states
#: figure's time, and none of these panels has tick labels at its top.
TITLE_Y = 1.0

#: The figures' resolution (dots per inch).
DPI = 90

#: The phase variables' units, z1 to z4.
UNITS = ("rad", "rad/s", "rad/s$^2$", "rad/s$^3$")

#: Moving windows (samples at 1 kHz): chatter's mean and band, and the states' mean.
CHATTER_WINDOW = 50
STATE_WINDOW = 20


def moving(y: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Centred moving mean, minimum and maximum over ``n`` samples (shorter at the ends)."""
    from scipy.ndimage import maximum_filter1d, minimum_filter1d, uniform_filter1d

    y = np.asarray(y, dtype=np.float64)
    n = max(1, min(n, y.size))
    return (
        uniform_filter1d(y, n, mode="nearest"),
        minimum_filter1d(y, n, mode="nearest"),
        maximum_filter1d(y, n, mode="nearest"),
    )


def _bins(n: int, points: int) -> int:
    """Samples per bin so that ``n`` samples make at most ``points // 2`` bins (1: no decimation)."""
    return 1 if n <= points else -(-n // (points // 2))


def envelope(t: np.ndarray, y: np.ndarray, points: int = POINTS) -> tuple[np.ndarray, np.ndarray]:
    """At most about ``points`` of the samples (t, y), keeping each bin's smallest and largest in
    time order: the line drawn through them has the original's envelope and every extreme."""
    y = np.asarray(y)
    k = _bins(y.size, points)
    if k == 1:
        return np.asarray(t), y
    m = y.size // k * k
    starts = np.arange(0, m, k)
    bins = y[:m].reshape(-1, k)
    keep = np.unique(np.concatenate([starts + bins.argmin(axis=1), starts + bins.argmax(axis=1), np.arange(m, y.size)]))
    return np.asarray(t)[keep], y[keep]


def _band(t: np.ndarray, lo: np.ndarray, hi: np.ndarray, points: int = POINTS) -> tuple[np.ndarray, ...]:
    """A band (lo, hi) at most ``points // 2`` wide: each bin's lowest lo and highest hi at its start."""
    k = _bins(lo.size, points)
    if k == 1:
        return t, lo, hi
    starts = np.arange(0, lo.size, k)
    return t[starts], np.minimum.reduceat(lo, starts), np.maximum.reduceat(hi, starts)


def _changes(t: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A piecewise-constant signal by its changes (and its ends): the same steps, drawn "post"."""
    keep = np.flatnonzero(np.concatenate([[True], y[1:] != y[:-1]]))
    if keep[-1] != y.size - 1:
        keep = np.append(keep, y.size - 1)
    return t[keep], y[keep]


def _line(ax, t: np.ndarray, y: np.ndarray, *args, **kwargs):
    return ax.plot(*envelope(t, y), *args, **kwargs)


def _fill(ax, t: np.ndarray, lo: np.ndarray, hi: np.ndarray, **kwargs):
    return ax.fill_between(*_band(t, lo, hi), **kwargs)


#: Where :func:`_legend` may put a legend, in matplotlib's order of preference for ``loc="best"``,
#: as (x, y) of the corner the legend sits in, in axes fractions.
CORNERS = {"upper right": (1.0, 1.0), "upper left": (0.0, 1.0), "lower left": (0.0, 0.0), "lower right": (1.0, 0.0)}


def _legend(ax, **kwargs) -> None:
    """A legend in the corner that covers the fewest of the drawn points (the lines' and the bands'
    vertices). matplotlib's ``loc="best"`` tries every vertex against every place one by one: a
    third of a figure's time; this counts them at once, over the four corners."""
    labels = len(ax.get_legend_handles_labels()[1])
    (x0, x1), (y0, y1) = ax.get_xlim(), ax.get_ylim()
    parts = [line.get_xydata() for line in ax.get_lines()]
    parts += [path.vertices for c in ax.collections for path in c.get_paths()]
    xy = np.concatenate([p for p in parts if len(p)] or [np.empty((0, 2))])
    fx, fy = (xy[:, 0] - x0) / ((x1 - x0) or 1.0), (xy[:, 1] - y0) / ((y1 - y0) or 1.0)
    w, h = 0.5, 0.05 + 0.07 * labels  # about the legend's size at fontsize 7-8, in axes fractions
    covered = {
        loc: int(np.count_nonzero((np.abs(fx - cx) <= w) & (np.abs(fy - cy) <= h))) for loc, (cx, cy) in CORNERS.items()
    }
    ax.legend(loc=min(CORNERS, key=lambda loc: covered[loc]), **kwargs)  # ties: the first (dict order)


def _chatter(ax, t: np.ndarray, y: np.ndarray, n: int, what: str) -> None:
    """A 1 kHz chattering signal as its moving mean inside its moving min-max band."""
    mean, lo, hi = moving(y, n)
    _fill(ax, t, lo, hi, color="tab:blue", alpha=0.25, lw=0, label=f"{what}: band over {n} ms")
    _line(ax, t, mean, lw=1.0, color="tab:blue", label=f"{what}: mean over {n} ms")


def _page(run: RunData) -> tuple[Any, np.ndarray, float, np.ndarray, Any, str]:
    """What every figure of a run starts from: pyplot, the internals, the first step's stamp, time
    since it, the marker of live gain changes, and the run's name for the title."""
    it = run.internals
    t0 = float(it[0, I_STAMP])
    events = [(s - t0, n, v) for s, n, v in run.gain_events]

    def mark(ax):
        """Each live gain change as a dotted line with its value."""
        for s, n, v in events:
            ax.axvline(s, color="r", lw=0.8, ls=":")
            ax.annotate(
                f"{n}={v:g}", (s, 1.0), xycoords=("data", "axes fraction"), fontsize=7, color="r", va="top", rotation=90
            )

    name = run.path.parent.name if run.path.name == "bag" else run.path.name
    return pyplot(), it, t0, it[:, I_STAMP] - t0, mark, name


def _axes_of(rows: int, cols: int, size: tuple[float, float], **grid: float) -> Any:
    fig, axes = pyplot().subplots(rows, cols, figsize=size, sharex=True, gridspec_kw={**MARGINS, **grid})
    for ax in axes.flat:
        ax.grid(True, alpha=0.3)
    return fig, axes


def _tracking_sheet() -> Any:
    fig, axes = _axes_of(2, 1, (10, 6.4))
    axes[0].set_ylabel("tip angle (rad)")
    axes[1].set_ylabel("$y - y_m$ (rad)")
    axes[1].set_xlabel("t (s)")
    return fig, axes


def _states_sheet() -> Any:
    fig, axes = _axes_of(2, 2, (11, 7.4), wspace=0.22)
    for i, ax in enumerate(axes.flat):
        ax.set_ylabel(f"$z_{i + 1}$ ({UNITS[i]})")
    for ax in axes[1]:
        ax.set_xlabel("t (s)")
    return fig, axes


def _control_sheet() -> Any:
    fig, axes = _axes_of(3, 1, (10, 8.4))
    axes[0].set_ylabel("u (V)")
    axes[1].set_ylabel(r"$\sigma / b_4$ (rad/s$^3$)")
    axes[2].set_ylabel(r"$\hat e$ (V)")
    axes[2].set_xlabel("t (s)")
    return fig, axes


#: Each figure's sheet: its size, its panels and what on them does not depend on the run.
SHEETS = {"tracking": _tracking_sheet, "states": _states_sheet, "control": _control_sheet}

#: Sheets drawn once already (:func:`_warm_sheets`), by name: one use each.
_WARM: dict[str, Any] = {}


def _sheet(name: str) -> Any:
    """A figure's sheet: the one this process warmed, where it has it, else a new one."""
    warm = _WARM.pop(name, None)
    return warm if warm is not None else SHEETS[name]()


def _warm_sheets(names: tuple[str, ...] = tuple(SHEETS)) -> None:
    """Each sheet drawn once with a stand-in line, which is then taken off: matplotlib makes an
    axis's ticks and lays out its fixed texts at a figure's first draw, about a third of its cost,
    and keeps them for the next. A warmed sheet draws the same pixels as a new one
    (test_figures.py compares the PNG bytes)."""
    import io

    from matplotlib.transforms import Bbox

    for name in names:
        fig, axes = SHEETS[name]()
        for ax in axes.flat:
            ax.plot([0.0, 20.0], [-1.0, 1.0])
        fig.savefig(io.BytesIO(), dpi=DPI)
        for ax in axes.flat:
            for line in list(ax.lines):
                line.remove()
            # as Axes.clear leaves them: the next artists set the limits afresh, from the first colour
            ax.dataLim.set(Bbox.null())
            ax.ignore_existing_data_limits = True
            ax.set_prop_cycle(None)
        _WARM[name] = (fig, axes)


def plot_run(run: RunData, out: Path, *, summary: dict[str, Any] | None = None) -> list[Path]:
    """The three figures of a run, drawn here one after the other (:class:`FigureWorkers` draws them
    side by side); ``summary``: the run's :func:`.report.summarize`, where the caller has it."""
    out.mkdir(parents=True, exist_ok=True)
    summary = summarize(run) if summary is None else summary
    return [draw(run, summary, out) for draw in DRAWERS]


def plot_tracking(run: RunData, summary: dict, out: Path) -> Path:
    """tracking.png: the tip, y_m and the set-point, and the tracking error."""
    plt, it, t0, t, mark, name = _page(run)
    fig, axes = _sheet("tracking")
    ax = axes[0]
    _line(ax, t, it[:, I_Z][:, 0], label="tip angle y (encoders)")
    true_t = tip_now = None
    if run.state is not None:
        true_t, tip_now = run.state[:, S_STAMP] - t0, run.state[:, S_THETA] + run.state[:, S_ALPHA]
        _line(ax, true_t, tip_now, lw=0.8, label="tip angle y (true)")
    _line(ax, t, it[:, I_ZM][:, 0], "--", label="reference model $y_m$")
    title = "tip angle"
    if (run.controller or {}).get("reference_model") in ("unit_dc", "courseware", "poles"):  # u_m: a tip angle
        ax.step(*_changes(t, it[:, I_UM]), where="post", color="k", lw=0.8, ls=":", label="set-point $u_m$")
        rad, frac, at = (summary[k] for k in ("tip_past_set_point_rad", "tip_past_set_point_fraction",
                                               "tip_past_set_point_at_s"))  # fmt: skip
        if rad is not None:  # the summary's figure (a true state joined on the stamps)
            title += f": the true tip went {rad:.3g} rad past the set-point at most ({frac:.0%} of the step)"
        if at is not None and true_t is not None and tip_now is not None:
            j = int(np.argmin(np.abs(true_t - at)))
            ax.plot([true_t[j]], [tip_now[j]], "v", color="tab:red", ms=8, label=f"largest excursion, t = {at:.2f} s")
    ax.set_title(title, fontsize=9, y=TITLE_Y)
    _legend(ax, fontsize=8)
    mark(ax)
    _line(axes[1], t, it[:, I_ERR], lw=0.8, label="y from the encoders (what the controller sees)")
    joined_tip = true_tip(run)
    if joined_tip is not None:  # the summary's RMS is of this one
        rows, tip = joined_tip
        _line(axes[1], t[rows], tip - it[rows, I_ZM][:, 0], lw=0.8, label="y true (plant/state)")
    rms, source = summary["rms_tracking_error"], summary["tracking_error_source"]
    axes[1].set_title(f"tracking error: RMS {rms:.4g} rad ({source})", fontsize=9, y=TITLE_Y)
    _legend(axes[1], fontsize=8)
    mark(axes[1])
    fig.suptitle(f"Tracking: {name}")
    path = out / "tracking.png"
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path


def plot_states(run: RunData, summary: dict, out: Path) -> Path:
    """states.png: each phase variable's mean and band against the reference model."""
    from flexjoint_ros.core.model import QuanserParams, phase_transform

    plt, it, _, t, mark, name = _page(run)
    # z3, z4 come from encoder counts through T and the filtered derivative: at 1 kHz
    # their quantisation swamps the comparison, so each panel shows the moving mean
    # against the model, the raw estimate as a band, and what one encoder count is worth.
    T = phase_transform(QuanserParams())
    counts = int((run.diagnostics or {}).get("counts_per_rev", 4096) or 4096)
    q = 2 * np.pi / counts
    fig, axes = _sheet("states")
    for i, ax in enumerate(axes.flat):
        z = it[:, I_Z][:, i]
        mean, lo, hi = moving(z, STATE_WINDOW)
        _fill(ax, t, lo, hi, color="tab:blue", alpha=0.2, lw=0, label=f"estimate: band over {STATE_WINDOW} ms")
        _line(ax, t, mean, lw=0.9, color="tab:blue", label=f"estimate: mean over {STATE_WINDOW} ms")
        _line(ax, t, it[:, I_ZM][:, i], "--", color="tab:orange", label="reference model")
        step = q * max(abs(T[i, 0]), abs(T[i, 1]))
        where = (f"one encoder count moves $z_{i + 1}$ by {step:.2g} {UNITS[i]}" if step > 0
                 else f"$z_{i + 1}$ from the filtered derivative of the encoders")  # fmt: skip
        ax.set_title(where, fontsize=8, y=TITLE_Y)
        _legend(ax, fontsize=7)
        mark(ax)
    fig.suptitle(f"Phase-variable states against the reference model: {name}")
    path = out / "states.png"
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path


def plot_control(run: RunData, summary: dict, out: Path) -> Path:
    """control.png: commanded, applied and asked voltage; sigma/b4 and the UDE's estimate."""
    from flexjoint_ros.core.model import QuanserParams, phase_model

    plt, it, t0, t, mark, name = _page(run)
    limit = summary["voltage_limit"]
    fig, axes = _sheet("control")
    if np.any(it[:, I_URAW] != it[:, I_U]):
        _line(axes[0], t, it[:, I_URAW], lw=0.6, color="0.6", label="asked by the law (before the limit)")
    if run.state is not None:
        # drawn first, wide and pale: the commanded line on top stays visible inside it. A
        # plant/state row holds the voltage applied over the sample that led to it: drawn
        # over that sample, one period before the row's stamp, beside the command it applied.
        applied = run.state[:, S_V]
        over = (
            run.state[:, S_STAMP] - float(np.median(np.diff(it[:, I_STAMP]))) if len(it) > 1 else run.state[:, S_STAMP]
        )
        label = "applied (plant)"
        joined = join_on_stamps(over, applied, it[:, I_STAMP])
        if joined is not None:
            rows, on = joined
            label += f": at most {np.max(np.abs(on - it[rows, I_U])):.2g} V from commanded"
        _line(axes[0], over - t0, applied, lw=3.0, alpha=0.35, color="tab:orange", label=label)
    _line(axes[0], t, it[:, I_U], lw=0.8, color="tab:blue", label="commanded")
    for sgn in (1, -1):
        axes[0].axhline(sgn * limit, color="r", ls=":", lw=1, label="limit" if sgn > 0 else None)
    axes[0].set_title(
        f"voltage: max |u| {summary['max_abs_voltage']:.3g} V, at the +/-{limit:g} V limit "
        f"{summary['time_at_voltage_limit_s']:.3f} s",
        fontsize=9,
        y=TITLE_Y,
    )
    axes[0].legend(fontsize=8, loc="upper right")
    # sigma = b'z + zeta carries a factor b4: sigma/b4 is in rad/s^3, a phase-variable rate
    b4 = phase_model(QuanserParams()).b4
    _chatter(axes[1], t, it[:, I_SIGMA] / b4, CHATTER_WINDOW, r"$\sigma / b_4$")
    axes[1].legend(fontsize=8, loc="upper right")
    _chatter(axes[2], t, it[:, I_EHAT], CHATTER_WINDOW, r"$\hat e$")
    axes[2].legend(fontsize=8, loc="upper right")
    for ax in axes:
        mark(ax)
    fig.suptitle(f"Control voltage, sliding variable and UDE estimate: {name}")
    path = out / "control.png"
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path


#: The figures in the order of :data:`FIGURES`.
DRAWERS = (plot_tracking, plot_states, plot_control)


def _warm(sheets: tuple[str, ...] = tuple(SHEETS)) -> None:
    """A worker's start: at the lowest priority, so that it takes only what the loop leaves idle
    (after the loop nothing else runs: the figures lose nothing by it); matplotlib and scipy's
    filters imported (0.2 s), and each figure's sheet drawn once (:func:`_warm_sheets`), which
    loads the fonts and the mathtext parser too, before there is anything to draw."""
    with contextlib.suppress(OSError):
        os.nice(19)
    moving(np.zeros(3), 2)
    _warm_sheets(sheets)


def _serve(tasks: Any, results: Any, sheets: tuple[str, ...]) -> None:
    """A worker's loop, its figures' ``sheets`` warmed: (index, drawer, arguments) in, (index,
    path) out; None for a figure that raised, which the caller draws again itself, so that its
    error is raised where it is seen."""
    _warm(sheets)
    while (job := tasks.get()) is not None:
        i, draw, args = job
        try:
            results.put((i, draw(*args)))
        except Exception:
            results.put((i, None))


class FigureWorkers:
    """Processes that draw a run's three figures side by side: figure i by worker i (modulo their
    number), which warms that figure's sheet only.

    Started before they are needed (``flexjoint run`` starts them with the loop), each has imported
    matplotlib by the time there is a run to draw, and the three figures take the time of the
    slowest instead of their sum. Spawned, not forked: the run's own process holds rclpy's threads.
    A figure that a worker did not draw (it died, or raised) is drawn by this process, so a failure
    says what it is. Closing them terminates them: they hold nothing but a warm matplotlib.
    """

    def __init__(self, workers: int = 3) -> None:
        import multiprocessing

        ctx = multiprocessing.get_context("spawn")
        self._results = ctx.Queue()
        self._tasks = [ctx.Queue() for _ in range(workers)]
        sheets = list(SHEETS)
        self._procs = [
            ctx.Process(target=_serve, args=(tasks, self._results, tuple(sheets[w::workers])), daemon=True)
            for w, tasks in enumerate(self._tasks)
        ]
        for proc in self._procs:
            proc.start()

    def plot_run(self, run: RunData, out: Path, *, summary: dict[str, Any] | None = None) -> list[Path]:
        """:func:`plot_run`, each figure in a worker of its own."""
        import queue

        out.mkdir(parents=True, exist_ok=True)
        summary = summarize(run) if summary is None else summary
        light = replace(run, topics={})  # the figures need the arrays, not the bag's messages
        for i, draw in enumerate(DRAWERS):
            self._tasks[i % len(self._tasks)].put((i, draw, (light, summary, out)))
        paths: dict[int, Path | None] = {}
        while len(paths) < len(DRAWERS):
            try:
                i, path = self._results.get(timeout=0.2)
            except queue.Empty:
                if all(p.is_alive() for p in self._procs):
                    continue
                break  # a worker died with a figure in hand: what is missing is drawn here
            paths[i] = path
        return [paths.get(i) or draw(run, summary, out) for i, draw in enumerate(DRAWERS)]

    def close(self) -> None:
        for proc in self._procs:
            proc.terminate()
        for proc in self._procs:
            proc.join(timeout=5.0)
        # Tasks a dead worker never took stay in the pipe: do not wait at exit to hand them over.
        for tasks in self._tasks:
            tasks.cancel_join_thread()
            tasks.close()
        self._results.close()

    def __enter__(self) -> FigureWorkers:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()
