"""The control figure shows the limit: commanded and applied voltage, the demand, the ±limit lines."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from flexjoint_ros.app import figures
from flexjoint_ros.app.report import I_STAMP, I_U, I_URAW, N_INTERNALS, RunData


@pytest.fixture
def saved(monkeypatch):
    """The figures plot_run makes, kept open instead of closed after saving."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    close = plt.close
    kept: list = []
    monkeypatch.setattr(plt, "close", kept.append)
    yield kept
    for fig in kept:
        close(fig)


def _run(n: int = 2000) -> RunData:
    it = np.zeros((n, N_INTERNALS))
    it[:, I_STAMP] = 100.0 + np.arange(n) * 1e-3
    demand = 14.0 * np.sin(np.linspace(0, 6, n))  # the law asks beyond the limit
    it[:, I_URAW] = demand
    it[:, I_U] = np.clip(demand, -10.0, 10.0)
    state = np.zeros((n, 7))
    state[:, 0] = it[:, I_STAMP] + 1e-3  # a plant/state row holds the voltage applied over the sample before it
    state[:, 6] = it[:, I_U]
    return RunData(Path("run/bag"), {}, it, state, [], {"voltage_limit": 10.0})


@pytest.mark.slow
def test_the_control_figure_draws_commanded_applied_demand_and_the_limit_lines(tmp_path, saved):
    paths = figures.plot_run(_run(), tmp_path)
    assert [p.name for p in paths] == ["tracking.png", "states.png", "control.png"]
    assert all(p.stat().st_size > 1000 for p in paths)
    ax = saved[-1].axes[0]
    labels = [line.get_label() for line in ax.get_lines()]
    assert "commanded" in labels and any(lab.startswith("applied (plant)") for lab in labels)
    assert any("asked by the law" in lab for lab in labels)
    flat = [line for line in ax.get_lines() if np.ptp(line.get_ydata()) == 0]
    assert sorted(float(line.get_ydata()[0]) for line in flat) == [-10.0, 10.0]
    title = ax.get_title()
    assert "at the +/-10 V limit" in title and "max |u| 10 V" in title
    assert "rad/s$^3$" in saved[-1].axes[1].get_ylabel()  # sigma shown as sigma/b4 with its unit


def _sweep_report():
    runs = []
    for k in (1.0, 5.0):
        for tau in (0.002, 0.01):
            rms = {(1.0, 0.002): None, (5.0, 0.002): 2.5}.get((k, tau), 0.01 * k)
            limit = 1.9 if (k, tau) == (5.0, 0.002) else 0.0
            runs.append({"k": k, "tau": tau, "uncertainty": 0.4, "rms_tracking_error": rms, "time_at_limit_s": limit})
    settings = {"plant": "quanser", "sample_time_s": 1e-3, "duration_s": 10.0, "voltage_limit_v": 10.0}
    return {"settings": settings, "runs": runs}


@pytest.mark.slow
def test_the_sweep_map_frames_cells_at_the_limit_and_keeps_its_labels_readable(tmp_path, saved):
    from matplotlib.patches import Rectangle

    from flexjoint_ros.app.sweep import _heatmap

    _heatmap(_sweep_report(), [1.0, 5.0], [0.002, 0.01], [0.4], tmp_path / "sweep.png")
    (fig,) = saved
    ax = fig.axes[0]
    frames = [p for p in ax.patches if isinstance(p, Rectangle) and p.get_edgecolor()[:3] == (1.0, 0.0, 0.0)]
    assert [(p.get_x() + 0.5, p.get_y() + 0.5) for p in frames] == [(1.0, 0.0)]  # k = 5, tau = 2 ms only
    texts = {t.get_text(): t.get_color() for t in ax.texts}
    assert texts["2.5\n1.9 s lim"] == "black"  # on the light (yellow) end: dark text
    assert texts["0.01"] == "white"  # on the dark end
    assert "diverged" in texts
    # the figure title sits above the panel titles, not on them
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    assert fig._suptitle.get_window_extent(renderer).y0 >= ax.title.get_window_extent(renderer).y1


@pytest.mark.slow
@pytest.mark.parametrize(("reference", "drawn"), [("unit_dc", True), ("paper", False)])
def test_the_tracking_figure_draws_the_set_point_only_where_u_m_is_a_tip_angle(tmp_path, saved, reference, drawn):
    from dataclasses import replace

    from flexjoint_ros.app.report import I_UM

    run = _run()
    run.internals[:, I_UM] = np.where(np.arange(len(run.internals)) < 1000, 0.35, -0.35)
    figures.plot_run(replace(run, controller={"reference_model": reference}), tmp_path)
    top = saved[0].axes[0]
    lines = {ln.get_label(): ln for ln in top.get_lines()}
    assert ("set-point $u_m$" in lines) == drawn
    if drawn:
        assert set(np.round(lines["set-point $u_m$"].get_ydata(), 6)) == {0.35, -0.35}


def test_the_tip_excursion_past_the_set_point_follows_the_last_move_of_the_set_point():
    from flexjoint_ros.app.report import tip_excursion

    r = np.array([0.35] * 4 + [-0.35] * 4)
    # up to 0.35 with 0.05 past it, then down to -0.35 with 0.07 past it (below it)
    y = np.array([0.1, 0.3, 0.40, 0.36, 0.2, -0.3, -0.42, -0.36])
    rad, frac = tip_excursion(r, y)
    assert rad == pytest.approx(0.07) and frac == pytest.approx(0.07 / 0.7)
    # short of the set-point is no excursion, however far
    assert tip_excursion(r, np.array([0.1, 0.2, 0.3, 0.3, 0.3, 0.0, -0.2, -0.3])) == (0.0, 0.0)


@pytest.mark.slow
def test_the_summary_and_the_tracking_figure_report_the_tips_excursion(tmp_path, saved):
    from flexjoint_ros.app.report import I_UM, summarize

    run = _run()
    run.internals[:, I_UM] = 0.35
    run.state[:, 0] = run.internals[:, 0]  # the true state at the control steps' stamps
    run.state[:, 2] = np.linspace(0.0, 0.42, len(run.state))  # theta: the tip ends 0.07 past 0.35
    run.controller = {"reference_model": "unit_dc"}
    s = summarize(run)
    assert s["tip_past_set_point_rad"] == pytest.approx(0.07) and s["tip_past_set_point_fraction"] == pytest.approx(0.2)
    figures.plot_run(run, tmp_path)
    assert "0.07 rad past the set-point" in saved[0].axes[0].get_title()
    run.controller = {"reference_model": "paper"}  # a rate command has no set-point
    assert summarize(run)["tip_past_set_point_rad"] is None


@pytest.fixture
def reviewed(monkeypatch):
    """Every figure saved while the test runs, with what a reviewer would flag in it."""
    import matplotlib

    matplotlib.use("Agg")
    from figreview import review
    from matplotlib.figure import Figure

    found: dict[str, list[str]] = {}
    save = Figure.savefig

    def savefig(self, fname, *args, **kwargs):
        save(self, fname, *args, **kwargs)
        found[Path(fname).name] = review(self)

    monkeypatch.setattr(Figure, "savefig", savefig)
    return found


@pytest.mark.slow
def test_a_runs_figures_read_with_units_legends_and_every_text_on_the_canvas(tmp_path, reviewed):
    from dataclasses import replace

    from flexjoint_ros.app.report import I_UM

    run = _run()
    run.internals[:, I_UM] = np.where(np.arange(len(run.internals)) < 1000, 0.35, -0.35)
    run.state[:, 2] = np.linspace(0.0, 0.42, len(run.state))
    figures.plot_run(replace(run, controller={"reference_model": "unit_dc"}), tmp_path)
    assert set(reviewed) == {"tracking.png", "states.png", "control.png"}
    assert reviewed == {name: [] for name in reviewed}


@pytest.mark.slow
def test_the_paper_and_sweep_figures_read_too_even_a_one_panel_sweep(tmp_path, reviewed):
    from flexjoint_ros.app.sweep import _heatmap

    report = _sweep_report()
    report["settings"]["reference"] = "unit_dc"
    _heatmap(report, [1.0, 5.0], [0.002, 0.01], [0.4], tmp_path / "sweep.png")
    from flexjoint_ros.app.paper import CASES, K_WITHOUT_UDE, _plot_case, _plot_without_ude, _simulate

    runs = {(k, tau): _simulate(k, tau, True) for k, tau in CASES if k in K_WITHOUT_UDE}
    runs.update({(k, None): _simulate(k, CASES[0][1], False) for k in K_WITHOUT_UDE})
    _plot_case(runs[CASES[0]], *CASES[0], tmp_path / "paper_case.png")
    _plot_without_ude(runs, tmp_path / "paper_without_ude.png")
    assert reviewed == {"sweep.png": [], "paper_case.png": [], "paper_without_ude.png": []}


@pytest.mark.slow
def test_the_control_figure_shows_commanded_inside_applied_and_chatter_as_mean_and_band(tmp_path, saved):
    run = _run()
    run.internals[:, 3] = 5e3 * np.sign(np.sin(np.arange(len(run.internals)) * 2.0))  # sigma chatters at 1 kHz
    figures.plot_run(run, tmp_path)
    top, sig = saved[-1].axes[0], saved[-1].axes[1]
    lines = {ln.get_label(): ln for ln in top.get_lines()}
    applied = next(ln for label, ln in lines.items() if label.startswith("applied (plant)"))
    assert applied.get_linewidth() > 2 * lines["commanded"].get_linewidth()  # wider, drawn under it
    assert top.get_lines().index(applied) < top.get_lines().index(lines["commanded"])
    assert "at most 0 V from commanded" in applied.get_label()
    mean = next(ln for ln in sig.get_lines() if "mean over 50 ms" in ln.get_label())
    assert np.max(np.abs(mean.get_ydata())) < 0.1 * np.max(np.abs(run.internals[:, 3]))  # the chatter averages out
    assert any("band over 50 ms" in c.get_label() for c in sig.collections)


@pytest.mark.slow
def test_the_states_figure_marks_what_one_encoder_count_is_worth(tmp_path, saved):
    import math

    from flexjoint_ros.app.figures import moving
    from flexjoint_ros.core.model import QuanserParams, phase_transform

    figures.plot_run(_run(), tmp_path)
    states = saved[1]
    q = 2 * math.pi / 4096
    T = phase_transform(QuanserParams())
    assert states.axes[0].get_title() == f"one encoder count moves $z_1$ by {q:.2g} rad"
    assert states.axes[2].get_title() == f"one encoder count moves $z_3$ by {q * abs(T[2, 1]):.2g} rad/s$^2$"
    assert "filtered derivative" in states.axes[1].get_title()
    y = np.array([0.0, 1.0, 0.0, 1.0, 0.0, 1.0])
    mean, lo, hi = moving(y, 3)  # centred, three samples
    assert list(lo) == [0.0] * 6 and list(hi) == [1.0] * 6
    assert mean[1] == pytest.approx(1 / 3) and mean[2] == pytest.approx(2 / 3)


@pytest.mark.slow
def test_the_figure_workers_draw_the_same_pictures_as_this_process_and_survive_a_dead_worker(tmp_path):
    """Side by side in three processes or one after the other here: the same PNG bytes. A worker
    killed before it draws leaves its figure to this process."""
    run = _run()
    here = figures.plot_run(run, tmp_path / "here")
    with figures.FigureWorkers() as workers:
        there = workers.plot_run(run, tmp_path / "workers")
    assert [p.name for p in there] == list(figures.FIGURES)
    assert [p.read_bytes() for p in there] == [p.read_bytes() for p in here]
    with figures.FigureWorkers(workers=2) as workers:
        workers._procs[0].kill()
        workers._procs[0].join()
        again = workers.plot_run(run, tmp_path / "one_dead")
    assert [p.read_bytes() for p in again] == [p.read_bytes() for p in here]
