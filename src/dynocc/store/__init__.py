"""The on-disk formats and the code that reads them.

grids.py      preprocessed segments (one ``.npz`` of grids per segment) and the manifest
              of splits; the only code that reads or writes that format
masks.py      the predicted dynamic masks of ``generate_masks``
datasets.py   dataset logic shared by every reader of the store (split filter, seeded
              subsets, segment cache, reading single arrays)
"""
