"""Sections of the claims report of ``platoon reproduce``, one module per part of the paper."""
