"""Argument checks shared by the algorithm and the callbacks."""

import math
from typing import Any

import numpy as np


def is_finite_number(value: Any) -> bool:
    """A finite int or float (numpy scalars included), not a bool."""
    return isinstance(value, int | float | np.integer | np.floating) and not isinstance(value, bool) and math.isfinite(value)


def is_positive_number(value: Any) -> bool:
    """A finite number > 0."""
    return is_finite_number(value) and value > 0


def is_positive_int(value: Any) -> bool:
    """An integer >= 1, not a bool."""
    return isinstance(value, int | np.integer) and not isinstance(value, bool) and value >= 1


def is_non_negative_int(value: Any) -> bool:
    """An integer >= 0, not a bool."""
    return isinstance(value, int | np.integer) and not isinstance(value, bool) and value >= 0


def check_positive(name: str, value: Any) -> None:
    """Raise ``ValueError`` naming ``name`` unless ``value`` is a finite number > 0."""
    if not is_positive_number(value):
        raise ValueError(f"{name} must be a finite float > 0, got {value!r}")


def check_non_negative(name: str, value: Any) -> None:
    """Raise ``ValueError`` naming ``name`` unless ``value`` is a finite number >= 0."""
    if not is_finite_number(value) or value < 0:
        raise ValueError(f"{name} must be a finite float >= 0, got {value!r}")
