"""Data sources and the one frame record they all produce (``frame.py``).

``sources/`` holds the data sources as plug-ins (one file each, registered as
``("source", name)``; ``data.source`` picks one). Their readers: ``sim/``, the embedded
simulated urban LiDAR world, whose segments ``archive.py`` stores as frame archives;
``waymo_v2/`` and ``semantickitti.py``, the real datasets; ``scans/``, a folder of scan
files with poses from a file or LiDAR odometry. Nothing downstream knows which source a
frame came from.
"""
