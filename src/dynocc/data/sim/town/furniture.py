"""Town-builder step: street furniture on the curb side of the sidewalks.

Along every road side, between the junction corners, a random sequence of bins, benches,
bollard rows, sign posts, parking meters, bike stands with parked bikes, bus shelters
and planters stand in the furniture zone (0.25 to 1.25 m behind the curb, clear of the pedestrian
path), skipping driveways. Each item is an unlabelled static object made of boxes and
vertical cylinders. World frame, metres, radians.
"""

from __future__ import annotations

import math

import numpy as np

from dynocc.data.sim.town.polyline import _rot90

# (kind, weight, length along the curb in metres)
FURNITURE_MIX = (
    ("bin", 0.22, 0.6),
    ("bench", 0.14, 1.9),
    ("bollards", 0.16, 4.5),
    ("sign_post", 0.18, 0.6),
    ("parking_meter", 0.12, 0.4),
    ("bike_stand", 0.12, 3.2),
    ("bus_shelter", 0.06, 4.2),
    ("planter", 0.16, 2.4),
)


class FurnitureMixin:
    """Adds street furniture (see the module docstring) to the static primitives."""

    def _near_driveway(self, xy, clearance_m: float) -> bool:
        if not self.driveways:
            return False
        curbs = np.array([d[0] for d in self.driveways])
        widths = np.array([d[3] for d in self.driveways])
        return bool(np.any(np.linalg.norm(curbs - xy, axis=1) < 0.5 * widths + clearance_m))

    def _street_furniture(self, side_line, side, start_m, stop_m, scale, busy: bool = False):
        """Fill ``side_line`` (the curb-side furniture line) from ``start_m`` to ``stop_m``
        (arc lengths along the road's centreline; ``scale``: side line over centreline
        length); ``busy`` (an avenue's sidewalk): items closer together."""
        gap_m = (0.5, 2.5) if busy else (1.0, 4.0)
        rng = self.rng
        names = [m[0] for m in FURNITURE_MIX]
        weights = np.array([m[1] for m in FURNITURE_MIX])
        lengths = {m[0]: m[2] for m in FURNITURE_MIX}
        a = start_m + float(rng.uniform(1.0, 6.0))
        while a < stop_m:
            kind = names[int(rng.choice(len(names), p=weights / weights.sum()))]
            half = 0.5 * lengths[kind]
            ends = side_line.tangents_at(np.array([a, a + 2 * half]) * scale)
            if half > 0.5 and float(ends[0] @ ends[1]) < 0.9995:  # long items only where straight
                kind, half = "bin", 0.5 * lengths["bin"]
            s = np.array([(a + half) * scale])
            xy = side_line.points_at(s)[0]
            tangent = side_line.tangents_at(s)[0]
            outward = side * _rot90(tangent)  # away from the road
            if a + 2 * half < stop_m and not self._near_driveway(xy, half + 0.8):
                if all(np.linalg.norm(xy - f) > half + 1.0 for f in self.furniture[-30:]):
                    self._furniture_item(kind, xy, tangent, outward)
                    self.furniture.append(xy)
            a += 2 * half + float(rng.uniform(*gap_m))

    def _furniture_item(self, kind, xy, along, outward):
        rng = self.rng
        yaw = math.atan2(along[1], along[0])
        z = self._terrain_z(xy[0], xy[1])
        if kind == "bin":
            obj = self._new_static(kind, (xy[0], xy[1], z + 0.5), (0.6, 0.6, 1.0), yaw)
            self.cylinders.append((np.array(xy, float), 0.3, (z - 0.1, z + 1.0), obj))
        elif kind == "bench":
            centre = xy + 0.2 * outward
            obj = self._box(kind, centre, yaw, 1.8, 0.55, 0.45)
            back = centre + 0.25 * outward
            self._box(None, back, yaw, 1.8, 0.08, 0.45, z_bottom=z + 0.45, obj=obj)
        elif kind == "bollard":  # a single one, as on a median's nose
            obj = self._new_static(kind, (xy[0], xy[1], z + 0.45), (0.25, 0.25, 0.9), yaw)
            self.cylinders.append((np.array(xy, float), 0.12, (z - 0.1, z + 0.9), obj))
        elif kind == "bollards":
            count = int(rng.integers(3, 6))
            obj = self._new_static(kind, (xy[0], xy[1], z + 0.45), (1.5 * count, 0.25, 0.9), yaw)
            for k in range(count):
                p = xy + (k - 0.5 * (count - 1)) * 1.4 * along
                zk = self._terrain_z(p[0], p[1])
                self.cylinders.append((np.array(p, float), 0.1, (zk - 0.1, zk + 0.9), obj))
        elif kind in ("sign_post", "parking_meter"):
            height = float(rng.uniform(2.3, 3.0)) if kind == "sign_post" else 1.3
            obj = self._new_static(kind, (xy[0], xy[1], z + height / 2), (0.6, 0.1, height), yaw)
            self.cylinders.append((np.array(xy, float), 0.04, (z - 0.1, z + height), obj))
            if kind == "sign_post":
                # Facing the traffic (across the curb) or the sidewalk; a plate across the
                # curb hangs off the post's sidewalk side, so it stays clear of the road.
                facing_traffic = int(rng.integers(0, 2)) == 0
                plate_yaw = yaw + (0.0 if facing_traffic else math.pi / 2)
                plate_xy = xy + (0.15 * outward if facing_traffic else 0.0)
                self._box(
                    None, plate_xy, plate_yaw, 0.05, 0.6, 0.6, z_bottom=z + height - 0.6, obj=obj
                )
            else:
                self._box(None, xy, yaw, 0.2, 0.2, 0.35, z_bottom=z + 1.0, obj=obj)
        elif kind == "bike_stand":
            count = int(rng.integers(2, 6))
            obj = self._new_static(kind, (xy[0], xy[1], z + 0.5), (3.2, 1.8, 1.0), yaw)
            bike_yaw = yaw + 0.5  # angled 30 degrees off the curb: 1.2 m deep
            for k in range(count):
                p = xy + (k - 0.5 * (count - 1)) * 0.75 * along + 0.35 * outward
                self._box(None, p, bike_yaw, 1.7, 0.45, 1.0, z_bottom=z, obj=obj)
        elif kind == "planter":  # a raised bed of low shrubs
            self._box(kind, xy + 0.2 * outward, yaw, 2.4, 0.8, float(rng.uniform(0.5, 1.1)))
        else:  # bus shelter: roof, back wall and one side panel
            centre = xy + 0.3 * outward  # 0.1 to 1.1 m behind the curb
            obj = self._new_static(kind, (centre[0], centre[1], z + 1.3), (4.0, 1.0, 2.6), yaw)
            self._box(None, centre, yaw, 4.0, 1.0, 0.1, z_bottom=z + 2.4, obj=obj)
            self._box(None, centre + 0.45 * outward, yaw, 4.0, 0.08, 2.2, z_bottom=z + 0.2, obj=obj)
            side_panel = centre + 1.95 * along + 0.05 * outward
            self._box(None, side_panel, yaw, 0.08, 0.9, 2.2, z_bottom=z + 0.2, obj=obj)
