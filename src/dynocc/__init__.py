"""dynocc: dynamics-aware occupancy prediction around an autonomous vehicle."""

__version__ = "0.1.0"
