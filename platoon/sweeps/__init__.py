"""Shipped sweep specifications (TOML) for ``platoon sweep``."""
