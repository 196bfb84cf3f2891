"""Symbolic stability analysis of trajectory-shaping platoon guidance (SymPy and CasADi).

The package never imports :mod:`platoon`. Heavy submodules load on first use, so that
``import analysis.models`` (needed by the code generator) stays cheap.
"""
from importlib import import_module

__all__ = [
    "RelativeModel",
    "Equilibrium",
    "stability_map",
    "stability_map_reference",
    "equilibrium_map",
    "spectral_abscissa",
    "check_paper_equations",
    "find_phase_portrait",
]

_LAZY = {
    "RelativeModel": "analysis.relative",
    "Equilibrium": "analysis.relative",
    "stability_map": "analysis.stability",
    "stability_map_reference": "analysis.stability",
    "equilibrium_map": "analysis.stability",
    "spectral_abscissa": "analysis.stability",
    "check_paper_equations": "analysis.paper",
    "find_phase_portrait": "analysis.portrait",
}


def __getattr__(name):
    if name in _LAZY:
        return getattr(import_module(_LAZY[name]), name)
    if name in ("models",):
        return import_module(f"analysis.{name}")
    raise AttributeError(f"module 'analysis' has no attribute {name!r}")
