"""``python -m platoon``: the command line, :func:`platoon.cli.main`."""
import sys

from platoon.cli import main

sys.exit(main())
