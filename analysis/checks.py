"""Shared checks of user input that are not tied to one data class (standard library only).

A check raises ``ValueError`` saying what was expected and what was received, before any work
starts; the command line turns it into one line and exit status 2. The seed check is used by
the command line (``--seed``), the sweep specs (``seeds``, ``monte_carlo.seed``), and its bound
by the scenario dataclasses of :mod:`platoon.config` (in their ``ConfigError``).
"""
from __future__ import annotations

from typing import Any

__all__ = ["SEED_MAX", "check_seed"]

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
