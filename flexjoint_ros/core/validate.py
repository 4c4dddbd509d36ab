"""The one check of a scalar parameter: a real number, finite, positive, with its unit in the message."""

from __future__ import annotations

import math
from collections.abc import Iterable

import numpy as np

from flexjoint_ros.errors import ParameterError

__all__ = ["finite_positive", "short"]


def finite_positive(name: str, value: object, unit: str = "") -> float:
    """``value`` as a float, or ParameterError naming ``name``, the value and the rule.

    ``unit`` follows the bound in the message (``" s"``, ``" V"``); a bool is
    not a number here, whatever Python says.
    """
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        msg = f"{name} must be a number, got {value!r}"
        raise ParameterError(msg)
    v = float(value)
    if not math.isfinite(v):
        msg = f"{name} must be finite, got {v!r}"
        raise ParameterError(msg)
    if v <= 0.0:
        msg = f"{name} must be > 0{unit}, got {v!r}"
        raise ParameterError(msg)
    return v


def short(value: object, limit: int = 60) -> str:
    """``repr(value)`` cut to about ``limit`` characters, for error messages.

    A hostile or mistaken value (a 10 MB string, a huge list) must not become a
    10 MB error message: strings and sequences are cut before ``repr``.
    """
    if isinstance(value, str) and len(value) > limit:
        return f"{value[:limit]!r}... ({len(value)} characters)"
    if isinstance(value, (list, tuple)) and len(value) > 8:
        head = ", ".join(short(v, 20) for v in value[:8])
        return f"[{head}, ...] ({len(value)} items)"
    r = repr(value)
    return r if len(r) <= 2 * limit else f"{r[: 2 * limit]}... ({len(r)} characters)"


def closest(name: str, known: Iterable[str], cutoff: float = 0.6) -> str | None:
    """The known name nearest to ``name`` (a typo's likely meaning), or None."""
    import difflib

    match = difflib.get_close_matches(name, list(known), n=1, cutoff=cutoff)
    return match[0] if match else None
