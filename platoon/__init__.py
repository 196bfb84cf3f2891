"""Simulation of aerial platoons under trajectory-shaping guidance with cooperative localization.

``import platoon`` stays light: it never imports SymPy or matplotlib. Numbers derived from the
symbolic models come through :mod:`platoon.loader` as generated CasADi functions.
"""
__version__ = "0.1.0"
