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
    "PlatoonChain",
    "string_stability",
    "string_stability_map",
    "string_stability_condition",
    "probability_of_instability",
    "robustness_map",
    "margins",
    "delay_margin_map",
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
    "PlatoonChain": "analysis.chain",
    "string_stability": "analysis.strings",
    "string_stability_map": "analysis.strings",
    "string_stability_condition": "analysis.strings",
    "probability_of_instability": "analysis.robustness",
    "robustness_map": "analysis.robustness",
    "margins": "analysis.loop_margins",
    "delay_margin_map": "analysis.loop_margins",
}


def __getattr__(name: str):
    if name in _LAZY:
        return getattr(import_module(_LAZY[name]), name)
    if name in ("models",):
        return import_module(f"analysis.{name}")
    raise AttributeError(f"module 'analysis' has no attribute {name!r}")
