"""Shipped scenario files (TOML), loadable by name."""
