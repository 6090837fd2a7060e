"""A ray-casting spinning LiDAR for the simulated urban world.

What lives where (frames and conventions are documented in ``sweep``):

* ``config``: :class:`LidarConfig` (Waymo-top-like intrinsics, noise, beam layout);
* ``sweep``: :func:`cast_sweep` and its result :class:`Sweep`;
* ``binning``: culling primitives and binning them by range-image column;
* ``terrain_pyramid``: the reachable heightfield window and its max-height pyramid;
* ``cast_kernel``: the per-ray numba loop over candidates and terrain;
* ``ray_shapes``, ``ray_terrain``: numba ray tests against boxes, cylinders, spheres and
  the bilinear heightfield.

Every name of the former single module ``lidar.py`` is re-exported here.
"""

from dynocc.data.frame import check_rigid as check_rigid
from dynocc.data.sim.lidar.binning import _KIND_BOX as _KIND_BOX
from dynocc.data.sim.lidar.binning import _KIND_CYLINDER as _KIND_CYLINDER
from dynocc.data.sim.lidar.binning import _KIND_SPHERE as _KIND_SPHERE
from dynocc.data.sim.lidar.binning import _bin_primitives as _bin_primitives
from dynocc.data.sim.lidar.binning import _build_column_lists as _build_column_lists
from dynocc.data.sim.lidar.cast_kernel import _cast_rays as _cast_rays
from dynocc.data.sim.lidar.config import _BEAM_SPACINGS as _BEAM_SPACINGS
from dynocc.data.sim.lidar.config import _WAYMO_WARP as _WAYMO_WARP
from dynocc.data.sim.lidar.config import LidarConfig
from dynocc.data.sim.lidar.config import _horizon_dense_warp as _horizon_dense_warp
from dynocc.data.sim.lidar.ray_shapes import _ray_box as _ray_box
from dynocc.data.sim.lidar.ray_shapes import _ray_cylinder as _ray_cylinder
from dynocc.data.sim.lidar.ray_shapes import _ray_sphere as _ray_sphere
from dynocc.data.sim.lidar.ray_shapes import _slab as _slab
from dynocc.data.sim.lidar.ray_terrain import _dda_start as _dda_start
from dynocc.data.sim.lidar.ray_terrain import _first_root_in_cell as _first_root_in_cell
from dynocc.data.sim.lidar.ray_terrain import _march_block as _march_block
from dynocc.data.sim.lidar.ray_terrain import _march_group as _march_group
from dynocc.data.sim.lidar.ray_terrain import _ray_terrain as _ray_terrain
from dynocc.data.sim.lidar.sweep import Sweep, cast_sweep
from dynocc.data.sim.lidar.terrain_pyramid import _TERRAIN_BLOCK_CELLS as _TERRAIN_BLOCK_CELLS
from dynocc.data.sim.lidar.terrain_pyramid import _TERRAIN_GROUP_BLOCKS as _TERRAIN_GROUP_BLOCKS
from dynocc.data.sim.lidar.terrain_pyramid import _build_block_max as _build_block_max
from dynocc.data.sim.lidar.terrain_pyramid import _terrain_window as _terrain_window
from dynocc.data.sim.scene import NO_HIT as NO_HIT
from dynocc.data.sim.scene import TERRAIN_HIT as TERRAIN_HIT
from dynocc.data.sim.scene import Scene as Scene

# fmt: off
__all__ = [
    "LidarConfig", "Sweep", "cast_sweep",
]
# fmt: on
