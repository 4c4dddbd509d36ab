"""The one check of a scalar parameter: a real number, finite, positive, with its unit in the message."""

from __future__ import annotations

import math

import numpy as np

from flexjoint_ros.errors import ParameterError

__all__ = ["finite_positive"]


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
