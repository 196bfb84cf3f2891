"""The ``platoon`` command line: one dispatcher, one module per subcommand.

Each module of :mod:`platoon.commands` listed in :data:`COMMANDS` has
``register(subparsers)``, which adds its parser and sets ``func(args) -> int``. Command modules
import heavy packages inside ``func`` only, so ``platoon --help`` is fast.

A mistake in the user's input (``ValueError`` or ``TypeError`` raised while validating, or
:class:`UsageError`) prints one line ``platoon: error: ...`` and exits with status 2, no
traceback; ``platoon --traceback COMMAND ...`` shows the full traceback instead.

Figures are written with the Agg backend: :func:`main` sets ``MPLBACKEND=Agg`` unless the user
chose a backend, once for every command (library code never selects a backend).
"""
from __future__ import annotations

import argparse
import importlib
import os
import sys

__all__ = ["main", "UsageError", "COMMANDS", "NumberFriendlyParser"]

#: Subcommand modules, in the order ``--help`` lists them.
COMMANDS = ("reproduce", "analyze", "export", "simulate", "mrclam", "sweep", "consistency")


class UsageError(ValueError):
    """A user mistake that the command line reports in one line with exit status 2."""


class NumberFriendlyParser(argparse.ArgumentParser):
    r"""``ArgumentParser`` that takes every negative float literal as a value, not an option.

    argparse's own matcher (``^-\d+$|^-\d*\.\d+$``) rejects e-notation (``-1e1``,
    ``-1e-1``) and ``-inf``/``-nan``, which then read as unknown options. Subparsers are built
    with the parent's class, so every subcommand gets the fix.
    """

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self._negative_number_matcher = _NegativeNumber()


class _NegativeNumber:
    """Stands for argparse's compiled pattern: ``match(text)`` true for ``-<float literal>``."""

    @staticmethod
    def match(text: str):
        if len(text) < 2 or text[0] != "-" or text[1] == "-":
            return None
        try:
            float(text)
        except ValueError:
            return None
        return True


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every available subcommand registered."""
    parser = NumberFriendlyParser(
        prog="platoon",
        description="Stability analysis and simulation of aerial platoons under "
        "trajectory-shaping guidance with cooperative localization.",
    )
    parser.add_argument(
        "--traceback", action="store_true",
        help="show the full traceback of an error instead of the one-line message",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name in COMMANDS:
        try:
            module = importlib.import_module(f"platoon.commands.{name}")
        except ModuleNotFoundError as exc:  # a command not built yet
            if exc.name != f"platoon.commands.{name}":
                raise
            continue
        module.register(sub)
    return parser


def main(argv=None) -> int:
    """Run the command line.

    Parameters
    ----------
    argv : list of str, optional
        Arguments without the program name; default ``sys.argv[1:]``.

    Returns
    -------
    int
        Exit status: 0 success, 1 a failed check, 2 a usage error.
    """
    parser = build_parser()
    args = parser.parse_args(argv)
    # The one backend choice of the toolkit: files, no windows (a user's MPLBACKEND wins).
    os.environ.setdefault("MPLBACKEND", "Agg")
    try:
        status = args.func(args)
    except (UsageError, ValueError, TypeError) as exc:
        if args.traceback or not getattr(exc, "user_facing", True) or _is_internal(exc):
            raise
        print(f"platoon: error: {exc}", file=sys.stderr)
        return 2
    except RuntimeError as exc:  # e.g. platoon.loader.GeneratedCodeError: one line with the fix
        if args.traceback or not getattr(exc, "user_facing", False):
            raise
        print(f"platoon: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("platoon: interrupted", file=sys.stderr)
        return 130
    return int(status or 0)


def _is_internal(exc: BaseException) -> bool:
    # Input validation raises before any work starts, from code of this project; a TypeError
    # raised inside numpy or CasADi is a bug and keeps its traceback.
    tb = exc.__traceback__
    last = None
    while tb is not None:
        last = tb
        tb = tb.tb_next
    if last is None:
        return False
    filename = last.tb_frame.f_code.co_filename
    return isinstance(exc, TypeError) and not ("/platoon/" in filename or "/analysis/" in filename)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
