"""matplotlib for the package's figures: on its Agg backend, which writes files and opens no
window (the commands run on machines without a display), imported only where a figure is drawn."""

from __future__ import annotations

from typing import Any

__all__ = ["pyplot"]


def pyplot() -> Any:
    """``matplotlib.pyplot``, on the Agg backend."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt
