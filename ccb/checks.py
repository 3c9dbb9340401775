"""Predicates for numbers given at the public boundary: what counts as a real number or an
integer (numpy scalars do, bools do not), shared so every module checks alike. Each caller
raises its own typed error with its own sentence."""

from __future__ import annotations

import math
import numbers

import numpy as np


def is_real(value) -> bool:
    """Whether `value` is a real number (int, float, a numpy scalar), not a bool."""
    return isinstance(value, numbers.Real) and not isinstance(value, bool | np.bool_)


def is_finite(value) -> bool:
    """Whether `value` is a finite real number (not a bool; an int too large for a float is
    not finite)."""
    try:
        return is_real(value) and math.isfinite(value)
    except OverflowError:
        return False


def is_integer(value) -> bool:
    """Whether `value` is an integer (a numpy one too), not a bool."""
    return isinstance(value, numbers.Integral) and not isinstance(value, bool | np.bool_)
