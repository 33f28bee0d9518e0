"""Argument checks shared by the packages (host side)."""

from __future__ import annotations

import numbers

import numpy as np


def is_integer(v) -> bool:
    """Whether ``v`` is an integer, Python's or numpy's; a bool is not one (``True`` would pass for 1)."""
    return isinstance(v, numbers.Integral) and not isinstance(v, (bool, np.bool_))


def is_real(v) -> bool:
    """Whether ``v`` is a real number, Python's or numpy's (scalars); a bool is not one."""
    return isinstance(v, numbers.Real) and not isinstance(v, (bool, np.bool_))
