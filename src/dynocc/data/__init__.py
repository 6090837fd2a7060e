"""Data sources and the one frame record they all produce (``frame.py``).

``sim/`` is the embedded simulated urban LiDAR world; ``archive.py`` stores any source's
segments as frame archives. Nothing downstream knows which source a frame came from.
"""
