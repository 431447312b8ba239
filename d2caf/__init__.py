"""d2caf: collaborative autonomy for unmanned maritime squads."""

__version__ = "0.1.0"
