"""Shared checks of user input that are not tied to one data class (NumPy and the standard library).

A check raises ``TypeError``/``ValueError`` saying what was expected and what was received,
before any work starts; the command line turns it into one line and exit status 2. This is
the one home of these checks:

* :func:`check_seed`: a seed in ``0 .. 2**64 - 1`` (the command line's ``--seed``, the sweep
  specs, :func:`platoon.simulate.simulate`; its bound is used by the scenario dataclasses of
  :mod:`platoon.config`, in their ``ConfigError`` naming the key);
* :func:`check_parameter`: a physical parameter of the pair (``v``, ``r_d``, ``omega``, the
  gains) within :data:`PARAMETER_RANGES` (``analysis.relative`` re-exports both);
* :func:`check_real`: any other real number that must be finite (and optionally > 0), such as
  an integration time or a tolerance;
* :func:`check_grid`: the two axes of a map over the pair's parameters and the fixed values
  beside them (the string-stability and delay-margin maps).
"""
from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike

__all__ = ["SEED_MAX", "check_seed", "PARAMETER_RANGES", "check_parameter", "check_real", "GRID_NAMES",
           "check_grid"]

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


#: Accepted range ``(low, high, unit)`` of every physical parameter, both ends included. The
#: results depend on ``v / r_d`` (the eigenvalue scale, 1/s), ``w = omega r_d / v`` and the
#: gains only; these bounds keep every intermediate (powers of ``v / r_d`` up to the third,
#: of ``w`` and of the gains up to the fifth) far from overflow and underflow, far beyond any
#: physical platoon (v up to 1000 km/s, r_d from 1 um to 1000 km).
PARAMETER_RANGES = {
    "v": (1e-6, 1e6, "m/s"),
    "r_d": (1e-6, 1e6, "m"),
    "omega": (-1e6, 1e6, "rad/s"),
    "k_target": (-1e6, 1e6, "-"),
    "k_attacker": (-1e6, 1e6, "-"),
}


def check_parameter(name: str, value: ArrayLike, *, array: bool = False,
                    label: str | None = None) -> float | np.ndarray:
    """Validate one physical parameter against :data:`PARAMETER_RANGES` (shared by the API).

    Parameters
    ----------
    name : {"v", "r_d", "omega", "k_target", "k_attacker"}
        Parameter name (units m/s, m, rad/s, -, -).
    value : float or array_like
        Value; an array only when ``array`` is true.
    array : bool
        Accept (and return) an array of any shape.
    label : str, optional
        Name used in the messages (default ``name``), e.g. ``"grid['v']"``.

    Returns
    -------
    float or numpy.ndarray
        The value as float (or float array).

    Raises
    ------
    TypeError
        Not a real number (or an array of them), or a bool.
    ValueError
        Not finite, or outside the accepted range (stated in the message).
    """
    lo, hi, unit = PARAMETER_RANGES[name]
    rng = f"[{lo:g}, {hi:g}] {unit}"
    name = label or name
    if array:
        if isinstance(value, bool):
            raise TypeError(f"{name} must be a real number or an array of them ({unit}), got {value!r}")
        try:
            a = np.asarray(value, dtype=float)
        except (TypeError, ValueError) as exc:
            raise TypeError(f"{name} must be a real number or an array of them ({unit}), got {value!r:.100}") from exc
        if a.dtype == bool or np.asarray(value).dtype == bool:
            raise TypeError(f"{name} must be real numbers ({unit}), got booleans")
        bad = ~np.isfinite(a) | (a < lo) | (a > hi)
        if bad.any():
            raise ValueError(f"{name} must be finite and in {rng}, got {float(a[bad].reshape(-1)[0])!r}")
        return a
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise TypeError(f"{name} must be a real number ({unit}), got {value!r} ({type(value).__name__})")
    value = float(value)
    if not (np.isfinite(value) and lo <= value <= hi):
        raise ValueError(f"{name} must be finite and in {rng}, got {value!r}")
    return value


def check_real(name: str, value: Any, unit: str = "", *, positive: bool = False) -> float:
    """A real number as ``float``: finite, and > 0 when ``positive``.

    Parameters
    ----------
    name : str
        How the value is named in the message (``"t_final"``, ``"SensorNoise.gps_sigma_m"``).
    value : float
        The value (a NumPy scalar is accepted; ``bool`` is not).
    unit : str
        Unit shown in the message (``"s"``); empty for none.
    positive : bool
        Require ``value > 0``.

    Returns
    -------
    float

    Raises
    ------
    TypeError
        Not a real number, or a bool.
    ValueError
        Not finite, or not > 0 when ``positive``.

    Examples
    --------
    >>> check_real("t_final", 40, "s", positive=True)
    40.0
    >>> check_real("t_final", 0.0, "s", positive=True)
    Traceback (most recent call last):
    ...
    ValueError: t_final must be finite and > 0 (s), got 0.0
    """
    shown = f" ({unit})" if unit else ""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise TypeError(f"{name} must be a real number{shown}, got {value!r} ({type(value).__name__})")
    value = float(value)
    if not np.isfinite(value) or (positive and value <= 0):
        raise ValueError(f"{name} must be finite{' and > 0' if positive else ''}{shown}, got {value!r}")
    return value


#: Names a map's grid may sweep, in the order the messages list them (units -, -, m/s, m, rad/s).
GRID_NAMES = ("k_target", "k_attacker", "v", "r_d", "omega")


def check_grid(grid: Any, fixed: dict) -> tuple[list, list]:
    """The two axes of a map's grid, checked against the fixed values given beside them.

    Parameters
    ----------
    grid : dict of str to array_like
        Exactly two axes named from :data:`GRID_NAMES`, each a non-empty 1-D array of finite
        numbers, shapes (n,) and (m,) (gains -, ``v`` m/s, ``r_d`` m, ``omega`` rad/s).
    fixed : dict of str to float or None
        The keyword values of ``v``, ``r_d``, ``omega``, ``k_target``, ``k_attacker`` (same
        units), None where not given: ``v``, ``r_d`` and ``omega`` are required unless on the
        grid, and a name on the grid must not also be fixed.

    Returns
    -------
    names : list of str
        The two axis names, in the grid's order.
    axes : list of numpy.ndarray
        The axes as float arrays, shapes (n,) and (m,).

    Raises
    ------
    ValueError
        Not two axes, an unknown name, an axis that is not a non-empty 1-D array of finite
        numbers, a name both on the grid and fixed, or a required fixed value missing.
    TypeError
        A fixed value that is not a real number.
    """
    if not isinstance(grid, dict) or len(grid) != 2:
        raise ValueError(f"grid must be a dict of exactly two axes from {GRID_NAMES}, got {grid!r:.200}")
    names = list(grid)
    bad = [n for n in names if n not in GRID_NAMES]
    if bad:
        raise ValueError(f"grid names {bad} are not parameters; accepted names: {GRID_NAMES}")
    axes = []
    for n in names:
        try:
            a = np.asarray(grid[n], dtype=float)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"grid[{n!r}] must be a 1-D array of finite numbers, got {grid[n]!r:.100}") from exc
        if a.ndim != 1 or a.size == 0 or not np.all(np.isfinite(a)):
            raise ValueError(f"grid[{n!r}] must be a non-empty 1-D array of finite numbers, got shape {a.shape}")
        axes.append(a)
    for n in names:
        if fixed.get(n) is not None:
            raise ValueError(f"{n} is on the grid; do not also pass {n}={fixed[n]!r}")
    missing = [n for n in ("v", "r_d", "omega") if n not in names and fixed.get(n) is None]
    if missing:
        raise ValueError(f"{', '.join(missing)} required (a fixed value) when not on the grid")
    for n, val in fixed.items():
        if val is not None and n not in names and (isinstance(val, bool) or np.ndim(val) != 0):
            raise TypeError(f"{n} must be a real number, got {val!r}")
    return names, axes
