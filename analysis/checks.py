"""Shared checks of user input that are not tied to one data class (standard library only).

Every check raises ``ValueError`` or ``TypeError`` saying what was expected and what was
received, before any work starts; the command line turns them into one line and exit status 2.
The scenario dataclasses of :mod:`platoon.config` wrap the same bounds in their
``ConfigError``.
"""
from __future__ import annotations

import math
from typing import Any

__all__ = ["SEED_MAX", "check_seed", "check_finite"]

#: Largest seed: NumPy's ``SeedSequence`` accepts any integer >= 0, but a seed is stored in
#: netCDF attributes and sweep records as an unsigned 64-bit integer.
SEED_MAX = 2**64 - 1


def check_seed(seed: Any, name: str = "seed") -> int:
    """A seed as an ``int`` in ``0 .. 2**64 - 1``.

    Parameters
    ----------
    seed : int
        The seed (a NumPy integer is accepted; ``bool`` is not).
    name : str
        How the value is named in the message (``"--seed"``, ``"seeds[2]"``).

    Returns
    -------
    int

    Raises
    ------
    ValueError
        If ``seed`` is not an integer in the range.

    Examples
    --------
    >>> check_seed(7)
    7
    >>> check_seed(2**64)
    Traceback (most recent call last):
    ...
    ValueError: seed must be an integer from 0 to 2**64 - 1 = 18446744073709551615, got 18446744073709551616
    """
    ok = not isinstance(seed, bool) and hasattr(seed, "__index__")
    value = seed.__index__() if ok else None
    if value is None or not 0 <= value <= SEED_MAX:
        raise ValueError(f"{name} must be an integer from 0 to 2**64 - 1 = {SEED_MAX}, got {seed!r}")
    return value


def check_finite(value: Any, name: str, *, unit: str = "", positive: bool = False) -> float:
    """A finite real number (optionally > 0) as a ``float``.

    Parameters
    ----------
    value : float
        The number (``bool`` is refused).
    name : str
        How it is named in the message (``"--v"``, ``"dt"``).
    unit : str
        Unit shown in the message (``"m/s"``).
    positive : bool
        Require ``value > 0``.

    Returns
    -------
    float

    Raises
    ------
    ValueError
        If ``value`` is not a finite number (or not > 0 with ``positive``).
    """
    try:
        v = float(value) if not isinstance(value, (bool, str, bytes)) else math.nan
    except (TypeError, ValueError, OverflowError):
        v = math.nan
    if not math.isfinite(v) or (positive and v <= 0):
        need = "a finite number > 0" if positive else "a finite number"
        raise ValueError(f"{name} must be {need}{' ' + unit if unit else ''}, got {value!r}")
    return v
