"""The simulated urban LiDAR world: town and traffic (``town``, ``actors``, ``world``), a
ray-casting spinning LiDAR (``lidar``), and frame records from both (``source``)."""
