"""The on-disk format of preprocessed segments and the manifest of splits (``grids.py``).
The only code that reads or writes it."""
