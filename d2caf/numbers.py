"""Checking numbers that come from outside the process.

``math.isfinite`` raises ``OverflowError`` for an int too large for a float and ``TypeError``
for a non-number. YAML and JSON integers have no bound (``10**400`` is a valid config value, RPC
parameter or message field), so a check written with it would escape a module's own error.
"""

from __future__ import annotations

import math
from typing import TypeGuard

__all__ = ["is_finite"]


def is_finite(value: object) -> TypeGuard[int | float]:
    """Whether ``value`` is an int or float that converts to a finite float.

    False for NaN, ±inf, ints beyond float range and non-numbers; never raises. A bool is an
    int, so ``True`` is finite, as with ``math.isfinite``: callers that refuse bools say so.
    A true answer narrows ``value`` to ``int | float`` for the type checker.
    """
    if isinstance(value, float):
        return math.isfinite(value)  # a float subclass is read by value, never converted
    if isinstance(value, int):
        try:
            # int's own conversion: a subclass's __float__ cannot raise or lie here
            int.__float__(value)
        except OverflowError:  # beyond float range (YAML/JSON integers have no bound)
            return False
        return True
    return False
