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
    state[:, 0] = it[:, I_STAMP]
    state[:, 6] = it[:, I_U]
    return RunData(Path("run/bag"), {}, it, state, [], {"voltage_limit": 10.0})


def test_the_control_figure_draws_commanded_applied_demand_and_the_limit_lines(tmp_path, saved):
    paths = figures.plot_run(_run(), tmp_path)
    assert [p.name for p in paths] == ["tracking.png", "states.png", "control.png"]
    assert all(p.stat().st_size > 1000 for p in paths)
    ax = saved[-1].axes[0]
    labels = [line.get_label() for line in ax.get_lines()]
    assert "commanded" in labels and "applied (plant)" in labels
    assert any("asked by the law" in lab for lab in labels)
    flat = [line for line in ax.get_lines() if np.ptp(line.get_ydata()) == 0]
    assert sorted(float(line.get_ydata()[0]) for line in flat) == [-10.0, 10.0]
    title = ax.get_title()
    assert "at the +/-10 V limit" in title and "max |u| 10 V" in title
    assert "rad/s$^3$" in saved[-1].axes[1].get_ylabel()  # sigma shown as sigma/b4 with its unit
