"""One module per ``platoon`` subcommand; each defines ``register(subparsers)``."""
