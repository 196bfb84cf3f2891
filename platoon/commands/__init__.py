"""One module per ``platoon`` subcommand; each defines ``register(subparsers)``.

The checks of options that several subcommands share live here, so that each reads and
words them the same way.
"""
from __future__ import annotations

import sys


def check_workers(workers: int | None) -> None:
    """Refuse a ``--workers`` below one, before any work starts.

    Parameters
    ----------
    workers : int or None
        The ``--workers`` option (worker processes of a local Dask cluster); None when it was
        not given.

    Raises
    ------
    ValueError
        ``--workers must be >= 1, got N``.
    """
    if workers is not None and workers < 1:
        raise ValueError(f"--workers must be >= 1, got {workers}")


def show_progress(off: bool) -> bool:
    """Whether to draw a progress bar: not turned off, and stderr is a terminal.

    Parameters
    ----------
    off : bool
        The option that turns it off (``--no-progress``, ``--quiet``).

    Returns
    -------
    bool
    """
    return not off and sys.stderr.isatty()
