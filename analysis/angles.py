"""The one angle convention of the toolkit: angles wrapped to (-pi, pi].

Every numeric wrap of an angle, in :mod:`analysis` and in :mod:`platoon`, is
:func:`wrap_angle` (``platoon`` imports it from here: ``analysis`` never imports ``platoon``).
This module imports NumPy only, so importing it never loads SymPy or CasADi. The symbolic
counterpart in the generated functions is ``atan2(sin a, cos a)`` (``analysis.models``), whose
range is the same (-pi, pi] in exact arithmetic.
"""
from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

__all__ = ["wrap_angle"]

_TWO_PI = 2.0 * np.pi


def wrap_angle(a: ArrayLike) -> np.ndarray | float:
    """Wrap angles to the half-open interval (-pi, pi].

    ``pi`` stays ``pi`` and ``-pi`` becomes ``pi``; an angle inside is returned unchanged;
    every other angle moves by a multiple of 2 pi into the interval (to rounding: just above
    pi may give pi). NaN stays NaN and an infinite angle gives NaN (it has no
    direction).

    Parameters
    ----------
    a : float or array_like
        Angles (rad), any shape.

    Returns
    -------
    numpy.ndarray or numpy.float64
        Same shape, in (-pi, pi] (rad); a scalar for a scalar input.

    Examples
    --------
    >>> import numpy as np
    >>> wrap_angle(np.array([np.pi, -np.pi, 3 * np.pi, -0.5 * np.pi])) / np.pi
    array([ 1. ,  1. ,  1. , -0.5])
    >>> float(wrap_angle(2 * np.pi + 0.25))
    0.25
    """
    a = np.asarray(a, dtype=float)
    with np.errstate(invalid="ignore"):
        out = np.pi - np.mod(np.pi - a, _TWO_PI)
        # np.mod may round a tiny negative argument up to 2 pi, which would give -pi.
        out = np.where(out <= -np.pi, out + _TWO_PI, out)
        # An angle already inside is returned as it is (bit for bit: wrapping is idempotent).
        out = np.where((a > -np.pi) & (a <= np.pi), a, out)
    return out[()] if out.ndim == 0 else out
