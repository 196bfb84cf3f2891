"""The one door through which :mod:`platoon` receives functions generated from the models.

INTERIM IMPLEMENTATION: builds the CasADi functions in memory from :mod:`analysis.models`.
The export issue replaces the internals (cache folder, compiled library, serialized fallback,
manifest check) without changing this API.

API
---
``load_functions(names=None) -> GeneratedFunctions``: a mapping ``name -> BatchFunction``,
also reachable as attributes (``fns.motion_jacobian``).

``BatchFunction(*args)``: every argument is an array whose *leading* axis is the batch
(shape ``(n, size)``), or a 1-D array of shape ``(size,)`` broadcast over the batch (at least one
argument must be batched, or all are 1-D and n = 1). Returns a tuple with one array per output:
``(n, size)`` for vector outputs, ``(n, rows, cols)`` for matrix outputs (Jacobians).
"""
from __future__ import annotations

import numpy as np

__all__ = ["BatchFunction", "GeneratedFunctions", "load_functions"]


class BatchFunction:
    """A generated function evaluated over a batch in one call.

    Parameters
    ----------
    function : casadi.Function
        Function of column-vector inputs.
    """

    def __init__(self, function):
        self.function = function
        self.name = function.name()
        self.input_names = tuple(function.name_in())
        self.output_names = tuple(function.name_out())
        self.input_sizes = tuple(function.size1_in(i) for i in range(function.n_in()))
        self.output_shapes = tuple(
            (function.size1_out(i), function.size2_out(i)) for i in range(function.n_out())
        )
        self._maps = {}

    def _mapped(self, n):
        f = self._maps.get(n)
        if f is None:
            f = self.function if n == 1 else self.function.map(n, "serial")
            self._maps[n] = f
        return f

    def __call__(self, *args):
        if len(args) != len(self.input_sizes):
            raise TypeError(
                f"{self.name} takes {len(self.input_sizes)} inputs {self.input_names}, "
                f"got {len(args)}"
            )
        arrays = [np.asarray(a, dtype=float) for a in args]
        n = max((a.shape[0] for a in arrays if a.ndim == 2), default=1)
        cols = []
        for a, size, name in zip(arrays, self.input_sizes, self.input_names):
            if a.ndim == 1:
                if a.shape[0] != size:
                    raise ValueError(f"{self.name}: input {name} must have size {size}, got {a.shape}")
                a = np.broadcast_to(a, (n, size))
            elif a.ndim != 2 or a.shape != (n, size):
                raise ValueError(
                    f"{self.name}: input {name} must have shape ({n}, {size}), got {a.shape}"
                )
            cols.append(np.ascontiguousarray(a.T))
        if n == 0:
            return tuple(np.zeros((0, r) if c == 1 else (0, r, c)) for r, c in self.output_shapes)
        res = self._mapped(n).call(cols)
        out = []
        for r, (rows, c) in zip(res, self.output_shapes):
            a = np.asarray(r)  # (rows, c * n)
            if c == 1:
                out.append(a.T.copy())
            else:
                out.append(a.reshape(rows, n, c).transpose(1, 0, 2).copy())
        return tuple(out)


class GeneratedFunctions(dict):
    """Mapping of function name to :class:`BatchFunction`, with attribute access."""

    key = "memory"
    source = "memory"

    def __getattr__(self, name):
        try:
            return self[name]
        except KeyError:
            raise AttributeError(name) from None


_CACHE: dict = {}


def load_functions(names=None) -> GeneratedFunctions:
    """Load the generated functions.

    Parameters
    ----------
    names : iterable of str, optional
        Which functions; default all (each model and its ``*_jacobian``).

    Returns
    -------
    GeneratedFunctions
    """
    from analysis.models import MODELS, build_casadi

    if "all" not in _CACHE:
        fns = GeneratedFunctions()
        for name in MODELS:
            fns[name] = BatchFunction(build_casadi(name))
            fns[name + "_jacobian"] = BatchFunction(build_casadi(name, jacobian=True))
        _CACHE["all"] = fns
    fns = _CACHE["all"]
    if names is None:
        return fns
    sub = GeneratedFunctions({n: fns[n] for n in names})
    return sub
