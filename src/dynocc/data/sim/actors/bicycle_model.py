"""Lateral model and motion of lane agents: pure pursuit and a kinematic bicycle model.

The front wheel angle comes from pure pursuit of a point ahead on the lane centreline
(cyclists keep 0.9 m right of it; vehicles pulling out of a parking spot follow a lateral
offset that decays to zero, vehicles parking drift into the strip); the pose integrates
a kinematic bicycle model about the rear axle. After moving, the agent's arc length along
its route is updated and junction reservations it no longer needs are released.

Part of :class:`~dynocc.data.sim.actors.traffic.Traffic` (a mixin). Metres, seconds,
radians.
"""

from __future__ import annotations

import math

from dynocc.data.sim.actors.constants import (
    HARD_SPEED_LIMIT_MPS,
    PARK_RAMP_M,
    PULL_OUT_LENGTH_M,
    ROUTE_HORIZON_M,
    TRACKING_POINT,
)
from dynocc.data.sim.actors.lane_agent import LaneAgent


class BicycleModelMixin:
    """Advances one lane agent by ``dt`` (see the module docstring)."""

    def _move(self, a: LaneAgent, dt: float) -> None:
        segs = self.segments
        v_new = min(max(0.0, a.v + a.accel * dt), HARD_SPEED_LIMIT_MPS)
        v_avg = 0.5 * (a.v + v_new)
        # Pure pursuit on the (offset) centreline.
        look = max(
            3.0 if a.kind != "cyclist" else 2.5, min(1.5 + 0.45 * a.v, 9.0), 0.8 * a.wheelbase
        )
        line, s_look = self._route_locate(a, a.s + look)
        px, py, dx, dy = line.pose_at(s_look)
        # In curves the rear axle runs inside the lane so that a point TRACKING_POINT x
        # wheelbase ahead of it stays on the centreline (long vehicles sweep less).
        lateral = a.lateral - 0.5 * line.curvature_at(s_look) * (TRACKING_POINT * a.wheelbase) ** 2
        if a.merge_offset > 0.0:
            t = min(1.0, (a.merge_u + look) / PULL_OUT_LENGTH_M)
            lateral += a.merge_offset * (1.0 - t * t * (3.0 - 2.0 * t))
        if a.park_lane >= 0 and a.route[0] == a.park_lane:
            # Drift into the parking strip over the last PARK_RAMP_M before the spot.
            t = min(1.0, max(0.0, 1.0 - (a.park_s - 1.5 - a.s - look) / PARK_RAMP_M))
            lateral += self.town.parking_offset_m(a.park_lane) * t * t * (3.0 - 2.0 * t)
        tx = px + lateral * dy - a.x
        ty = py - lateral * dx - a.y
        c, s = math.cos(a.yaw), math.sin(a.yaw)
        local_x = c * tx + s * ty
        local_y = -s * tx + c * ty
        dist2 = max(local_x * local_x + local_y * local_y, 1e-6)
        steer = math.atan(2.0 * a.wheelbase * local_y / dist2)
        a.steer = max(-a.max_steer, min(a.max_steer, steer))
        a.yaw_rate = v_avg * math.tan(a.steer) / a.wheelbase
        yaw_mid = a.yaw + 0.5 * a.yaw_rate * dt
        a.x += v_avg * math.cos(yaw_mid) * dt
        a.y += v_avg * math.sin(yaw_mid) * dt
        a.yaw = (a.yaw + a.yaw_rate * dt + math.pi) % (2 * math.pi) - math.pi
        a.v = v_new
        a.merge_u += v_avg * dt
        if a.merge_offset > 0.0 and a.merge_u > PULL_OUT_LENGTH_M:
            a.merge_offset = 0.0
        # Track the rear axle's arc length along the route (two Newton steps).
        s_new = a.s + v_avg * dt
        for _ in range(2):
            qx, qy, ux, uy = self._route_pose(a, s_new)
            s_new += (a.x - qx) * ux + (a.y - qy) * uy
        s_new = max(s_new, a.s - 0.5)
        a.route_ahead -= s_new - a.s
        a.s = s_new
        while a.s >= segs[a.route[0]].length and len(a.route) > 1:
            a.s -= segs[a.route[0]].length
            a.prev_seg = a.route.pop(0)
        if a.route_ahead < ROUTE_HORIZON_M:
            self._extend_route(a)
        # Release junction reservations once the rear has left the connector.
        if a.holds:
            current = a.route[0]
            keep = []
            for hold in a.holds:
                j, conn, entered = hold
                if current == conn:
                    hold[2] = True
                    keep.append(hold)
                    continue
                exit_lane = segs[conn].exit_lane
                if entered and (current != exit_lane or a.s - a.rear_overhang > 0.0):
                    self.commits[j].pop(a.track_id, None)
                    continue
                if not entered and conn not in a.route and current != exit_lane:
                    self.commits[j].pop(a.track_id, None)
                    continue
                if current == exit_lane:
                    hold[2] = True
                keep.append(hold)
            a.holds = keep
        if a.v < 0.05:
            a.stopped_time += dt
        else:
            a.stopped_time = 0.0
