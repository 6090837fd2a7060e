"""Town-builder step: clutter against the facades of buildings that front the sidewalk.

In front of a building standing on the building line (setback under 0.4 m), a random
sequence of stoops, A-frame signs, planters, bikes leaning on the wall, waste containers
and cafe tables fills the facade zone: the strip of sidewalk from the facade to 0.7 m in
front of it, clear of the pedestrian path nearer the curb, skipping driveways. Each item is
an unlabelled static object made of boxes. World frame, metres, radians.
"""

from __future__ import annotations

import math

import numpy as np

# (kind, weight, length along the facade in metres)
FACADE_MIX = (
    ("stoop", 0.22, 1.8),
    ("a_frame", 0.14, 0.6),
    ("planter", 0.20, 1.4),
    ("bikes", 0.16, 2.4),
    ("container", 0.14, 1.3),
    ("cafe", 0.14, 2.6),
)
FACADE_ZONE_M = (
    0.7  # depth of the facade zone in front of the wall (pedestrians walk nearer the curb)
)


class FacadeClutterMixin:
    """Adds facade clutter (see the module docstring) to the static primitives."""

    def _facade_clutter(self, wall_start, along, outward, width_m: float) -> None:
        """Fill the facade zone of one building front.

        Args:
            wall_start: ``(2,)`` world xy of the front wall's first corner.
            along: ``(2,)`` unit vector along the front wall.
            outward: ``(2,)`` unit vector from the road towards the building.
            width_m: length of the front wall.
        """
        rng = self.rng
        names = [m[0] for m in FACADE_MIX]
        weights = np.array([m[1] for m in FACADE_MIX])
        lengths = {m[0]: m[2] for m in FACADE_MIX}
        along = np.asarray(along, float)
        outward = np.asarray(outward, float)
        a = float(rng.uniform(0.3, 3.0))
        while True:
            kind = names[int(rng.choice(len(names), p=weights / weights.sum()))]
            length = lengths[kind]
            if a + length > width_m - 0.3:
                break
            xy = np.asarray(wall_start, float) + (a + 0.5 * length) * along
            if not self._near_driveway(xy, 0.5 * length + 0.5):
                self._facade_item(kind, xy, along, outward)
            a += length + float(rng.uniform(0.5, 2.5))

    def _facade_item(self, kind, wall_xy, along, outward):
        """One item centred on the wall at ``wall_xy``, standing in front of it."""
        rng = self.rng
        yaw = math.atan2(along[1], along[0])

        def front(depth):  # centre of an item of this depth standing against the wall
            return wall_xy - (0.5 * depth + 0.02) * outward

        if kind == "stoop":  # the landing in front of a raised entrance
            width = float(rng.uniform(1.2, 1.8))
            self._box(kind, front(0.6), yaw, width, 0.6, float(rng.uniform(0.45, 0.6)))
        elif kind == "a_frame":
            self._box(kind, wall_xy - 0.45 * outward, yaw, 0.6, 0.45, 1.0)
        elif kind == "planter":
            self._box(kind, front(0.5), yaw, 1.4, 0.5, float(rng.uniform(0.6, 1.0)))
        elif kind == "bikes":  # bikes leaning on the wall, side by side
            count = int(rng.integers(1, 4))
            obj = None
            for k in range(count):
                xy = front(0.45) + (k - 0.5 * (count - 1)) * 0.8 * along
                obj = self._box(kind if obj is None else None, xy, yaw, 1.7, 0.45, 1.05, obj=obj)
        elif kind == "container":  # a wheeled waste container
            self._box(kind, front(0.65), yaw, 1.3, 0.65, float(rng.uniform(1.05, 1.3)))
        else:  # cafe: two tables with a chair each, in front of a shop
            obj = None
            for k in (-1, 1):
                xy = front(0.6) + 0.65 * k * along
                obj = self._box(kind if obj is None else None, xy, yaw, 0.6, 0.6, 0.75, obj=obj)
                chair = xy + 0.45 * k * along
                self._box(None, chair, yaw, 0.4, 0.4, 0.9, obj=obj)
