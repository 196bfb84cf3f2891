"""Shared fixtures: one seeded generator, and a private cache folder for generated code."""
import atexit
import os
import shutil
import tempfile

import numpy as np
import pytest

# Set before any test imports the loader, and inherited by subprocesses (CLI, notebooks).
_CACHE = tempfile.mkdtemp(prefix="platoon-cache-")
atexit.register(shutil.rmtree, _CACHE, ignore_errors=True)
os.environ.setdefault("PLATOON_CACHE_DIR", _CACHE)
os.environ.setdefault("MPLBACKEND", "Agg")


@pytest.fixture
def rng():
    """The only source of randomness in the tests."""
    return np.random.default_rng(20240611)
