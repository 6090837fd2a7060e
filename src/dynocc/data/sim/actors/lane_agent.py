"""State of one lane agent (vehicle, cyclist or the ego).

Agent reference point: vehicles and cyclists carry the position of the *rear axle centre*
(``x, y``), the box centre lies ``length/2 - rear_overhang`` ahead of it along the heading.
World frame (x east, y north, z up), metres, seconds, radians.
"""

from __future__ import annotations

import math

import numpy as np


class LaneAgent:
    """A vehicle, cyclist or the ego driving along the lane graph.

    State: rear-axle position ``x, y`` (m), ``yaw`` (rad), speed ``v`` (m/s, >= 0), front
    wheel angle ``steer`` (rad), ``yaw_rate`` (rad/s); ``route`` (lane segment indices,
    ``route[0]`` the current one, planned ``ROUTE_HORIZON_M`` ahead) and ``s``, the rear
    axle's arc length along ``route[0]``; ``lateral`` (m, right of the centreline; cyclists).
    Per step: ``ns_junction / ns_connector / ns_dist`` (next stop line: junction, the
    movement through it, front-to-line distance in m), ``control_ok`` (signal or sign lets
    it go), ``queue_head`` (first in its queue), ``leader*`` (nearest agent ahead).
    ``holds``: junction reservations ``[junction, connector, entered]``; ``merge_*``: the
    pull-out from a parking spot; ``park_lane / park_s``: a parking manoeuvre in progress.
    """

    __slots__ = (
        "track_id",
        "kind",
        "class_id",
        "is_ego",
        "length",
        "width",
        "height",
        "rear_overhang",
        "wheelbase",
        "max_steer",
        "a_max",
        "b_comf",
        "headway_s",
        "min_gap_m",
        "desired_speed",
        "x",
        "y",
        "yaw",
        "v",
        "steer",
        "yaw_rate",
        "accel",
        "route",
        "s",
        "prev_seg",
        "lateral",
        "merge_offset",
        "merge_u",
        "holds",
        "stop_since",
        "stop_junction",
        "rng",
        "ns_junction",
        "ns_connector",
        "ns_dist",
        "control_ok",
        "front_ext",
        "route_ahead",
        "stopped_time",
        "leader",
        "leader_gap",
        "leader_v",
        "queue_head",
        "park_lane",
        "park_s",
        "convoy_leader",
    )

    def __init__(self, track_id: int, kind: str, rng: np.random.Generator):
        self.track_id = track_id
        self.kind = kind
        self.is_ego = kind == "ego"
        self.rng = rng
        self.x = self.y = self.yaw = self.v = self.steer = self.yaw_rate = self.accel = 0.0
        self.route: list[int] = []
        self.s = 0.0
        self.prev_seg = -1
        self.lateral = 0.0
        self.merge_offset = 0.0
        self.merge_u = 0.0
        self.holds: list[list] = []  # [junction, connector, entered]
        self.stop_since = -1.0
        self.stop_junction = -1
        self.ns_junction = -1
        self.ns_connector = -1
        self.ns_dist = math.inf
        self.control_ok = False
        self.route_ahead = 0.0
        self.stopped_time = 0.0
        self.leader = None
        self.leader_gap = math.inf
        self.leader_v = 0.0
        self.queue_head = False
        self.park_lane = -1  # parking manoeuvre: curb lane and rear-axle arc length of the spot
        self.park_s = 0.0
        self.convoy_leader = None  # an agent ahead whose route choices this one copies

    def set_dims(self, length, width, height, rear_overhang, wheelbase):
        self.length = float(length)
        self.width = float(width)
        self.height = float(height)
        self.rear_overhang = float(rear_overhang)
        self.wheelbase = float(wheelbase)
        self.front_ext = self.length - self.rear_overhang

    def box_center_xy(self) -> tuple[float, float]:
        c = 0.5 * self.length - self.rear_overhang
        return self.x + c * math.cos(self.yaw), self.y + c * math.sin(self.yaw)
