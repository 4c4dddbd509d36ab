"""Read a figure as a reviewer would: every text inside the canvas, every axis with a unit, a
legend wherever a panel has several labelled curves."""

from __future__ import annotations

import re

UNIT = re.compile(r"\([^()]*\S[^()]*\)\s*$|\(\$?[^()]+\$?\)")


def review(fig) -> list[str]:
    """What would be flagged; empty when the figure reads."""
    from matplotlib.text import Text

    fig.canvas.draw()
    r = fig.canvas.get_renderer()
    W, H = fig.bbox.width, fig.bbox.height
    problems = []
    hidden = set()  # tick labels of ticks outside the view: matplotlib keeps them, never draws them
    for ax in fig.axes:
        for axis in (ax.xaxis, ax.yaxis):
            lo, hi = sorted(axis.get_view_interval())
            for tick in axis.get_major_ticks() + axis.get_minor_ticks():
                if not lo - 1e-9 * abs(hi - lo) <= tick.get_loc() <= hi + 1e-9 * abs(hi - lo):
                    hidden |= {id(tick.label1), id(tick.label2)}
    for t in fig.findobj(Text):
        if not t.get_visible() or not t.get_text().strip() or id(t) in hidden:
            continue
        b = t.get_window_extent(r)
        if b.x0 < -1 or b.y0 < -1 or b.x1 > W + 1 or b.y1 > H + 1:
            problems.append(f"text {t.get_text()[:50]!r} leaves the canvas ({b.x0:.0f}..{b.x1:.0f} of {W:.0f} px)")
    for ax in fig.axes:
        shows_x = any(lab.get_visible() and lab.get_text() for lab in ax.xaxis.get_ticklabels())
        shows_y = any(lab.get_visible() and lab.get_text() for lab in ax.yaxis.get_ticklabels())
        if shows_x and not UNIT.search(ax.get_xlabel()):
            problems.append(f"x axis {ax.get_xlabel()!r} of {ax.get_title()!r} has no unit")
        if shows_y and not UNIT.search(ax.get_ylabel()):
            problems.append(f"y axis {ax.get_ylabel()!r} of {ax.get_title()!r} has no unit")
        labelled = [
            a.get_label()
            for a in (*ax.get_lines(), *ax.collections, *ax.patches)
            if a.get_label() and not a.get_label().startswith("_")
        ]
        if len(labelled) >= 2 and ax.get_legend() is None:
            problems.append(f"panel {ax.get_title()!r} has {len(labelled)} labelled curves and no legend")
    return problems
