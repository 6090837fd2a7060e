"""Traffic setup: parked vehicles in the parking strips, the ego and the moving agents.

Part of :class:`~dynocc.data.sim.actors.traffic.Traffic` (a mixin); the order of random
draws is that of the construction in ``Traffic.__init__``.
"""

from __future__ import annotations

import math

from dynocc.data.frame import ObjectClass
from dynocc.data.sim.actors.constants import (
    CYCLIST_OFFSET_M,
    EGO_HEIGHT_M,
    EGO_LENGTH_M,
    EGO_REAR_OVERHANG_M,
    EGO_WHEELBASE_M,
    EGO_WIDTH_M,
    HARD_SPEED_LIMIT_MPS,
)
from dynocc.data.sim.actors.lane_agent import LaneAgent
from dynocc.data.sim.actors.parking import ParkedVehicle
from dynocc.data.sim.actors.vehicle_types import (
    MOVING_MIX,
    PARKED_MIX,
    VEHICLE_TYPES,
    VehicleType,
    _pick,
    _sample_vehicle_dims,
)

# So the ego drives among other road users, as in a busy street: the first moving vehicles
# start behind the ego in its lane (cars a little faster than the ego that take its turns:
# they catch up and follow it), and a share
# of the others on lanes near the ego (lane midpoint within the radius, metres).
EGO_FOLLOWERS = 3
NEAR_EGO_SHARE = 0.5
NEAR_EGO_RADIUS_M = 70.0


class PlacementMixin:
    """Places the parked vehicles and the lane agents (ego first) at construction."""

    def _new_id(self) -> int:
        tid = self._next_track_id
        self._next_track_id += 1
        return tid

    def _place_parked(self, count: int):
        rng = self.rng
        spots = []
        for seg in self.segments:
            for a, b in seg.parking:
                pos = a + float(rng.uniform(0.0, 3.0))
                while True:
                    kind = _pick(rng, PARKED_MIX)
                    dims = _sample_vehicle_dims(rng, kind)
                    if pos + dims[0] > b:
                        break
                    spots.append((seg.index, pos + dims[0] / 2, kind, dims))
                    pos += dims[0] + float(rng.uniform(0.4, 1.2))
        count = min(count, len(spots))  # a town with fewer spots fills every one
        chosen = sorted(rng.choice(len(spots), size=count, replace=False).tolist())
        for k in chosen:
            lane, s_center, kind, (length, width, height, ro, wb) = spots[k]
            offset = self.town.parking_offset_m(lane)
            line = self.segments[lane].centreline
            px, py, dx, dy = line.pose_at(s_center)
            yaw = math.atan2(dy, dx)
            back = 0.5 * length - ro
            x = px + offset * dy - back * dx
            y = py - offset * dx - back * dy
            self.parked.append(
                ParkedVehicle(
                    self._new_id(), kind, lane, s_center, x, y, yaw, length, width, height, ro, wb
                )
            )

    def _init_agent(self, agent: LaneAgent, dims, vt: VehicleType | None):
        rng = self.rng
        agent.set_dims(*dims)
        if vt is not None:
            agent.class_id = int(vt.class_id)
            agent.max_steer = vt.max_steer
            agent.a_max = float(rng.uniform(*vt.accel))
            agent.desired_speed = float(min(rng.uniform(*vt.desired_speed), HARD_SPEED_LIMIT_MPS))
        agent.b_comf = 2.5 if agent.kind != "cyclist" else 2.0
        agent.headway_s = float(rng.uniform(1.1, 1.6))
        agent.min_gap_m = 2.0 if agent.kind != "cyclist" else 1.5

    def _place_moving(self, config, ego_rng):
        rng = self.rng
        lanes = [s for s in self.segments if s.kind == "lane" and s.length > 25.0]
        taken: dict[int, list[tuple[float, float]]] = {}

        def try_place(
            agent: LaneAgent, tries: int = 1000, pool=lanes, s_max=math.inf, s_min=0.0
        ) -> bool:
            for attempt in range(tries):
                choices = pool if attempt < tries // 2 else lanes
                seg = choices[int(rng.integers(len(choices)))]
                lo = max(agent.rear_overhang + 2.0, s_min)
                hi = seg.length - agent.front_ext - 12.0
                if choices is pool:
                    hi = min(hi, s_max)
                if hi <= lo:
                    continue
                s = float(rng.uniform(lo, hi))
                body = (s - agent.rear_overhang - 3.0, s + agent.front_ext + 3.0)
                if any(body[0] < b and a < body[1] for a, b in taken.get(seg.index, [])):
                    continue
                taken.setdefault(seg.index, []).append(body)
                agent.route = [seg.index]
                agent.s = s
                px, py, dx, dy = seg.centreline.pose_at(s)
                agent.x = px + agent.lateral * dy
                agent.y = py - agent.lateral * dx
                agent.yaw = math.atan2(dy, dx)
                self._extend_route(agent)
                return True
            return False

        ego = LaneAgent(0, "ego", ego_rng)
        ego.set_dims(EGO_LENGTH_M, EGO_WIDTH_M, EGO_HEIGHT_M, EGO_REAR_OVERHANG_M, EGO_WHEELBASE_M)
        ego.class_id = int(ObjectClass.VEHICLE)
        ego.max_steer = 0.6
        ego.a_max = 1.8
        ego.b_comf = 2.5
        ego.headway_s = 1.4
        ego.min_gap_m = 2.5
        ego.desired_speed = float(config.ego_max_speed_mps)
        room_for_followers = EGO_FOLLOWERS * 9.0 + 6.0
        if not (try_place(ego, 2000, s_min=room_for_followers) or try_place(ego, 2000)):
            raise ValueError("could not place the ego vehicle")
        self.agents.append(ego)
        ego_xy = (ego.x, ego.y)
        near = [
            s
            for s in lanes
            if math.dist(s.centreline.pose_at(0.5 * s.length)[:2], ego_xy) < NEAR_EGO_RADIUS_M
        ] or lanes
        ego_lane = [self.segments[ego.route[0]]]
        behind_ego_s = ego.s - ego.rear_overhang - 4.0
        specs = [_pick(rng, MOVING_MIX) for _ in range(config.num_moving_vehicles)]
        specs[:EGO_FOLLOWERS] = ["car"] * min(EGO_FOLLOWERS, len(specs))
        specs += ["cyclist"] * config.num_cyclists
        for k, kind in enumerate(specs):
            agent = LaneAgent(self._new_id(), kind, rng)
            if kind == "cyclist":
                agent.lateral = CYCLIST_OFFSET_M
            self._init_agent(agent, _sample_vehicle_dims(rng, kind), VEHICLE_TYPES[kind])
            pool, s_max = (near if rng.random() < NEAR_EGO_SHARE else lanes), math.inf
            if k < EGO_FOLLOWERS:  # a little faster than the ego: it catches up and follows
                pool, s_max = ego_lane, behind_ego_s - 9.0 * k
                agent.desired_speed = max(agent.desired_speed, ego.desired_speed + 0.5)
                agent.convoy_leader = ego
            if not try_place(agent, pool=pool, s_max=s_max):
                field_name = "num_cyclists" if kind == "cyclist" else "num_moving_vehicles"
                value = getattr(config, field_name)
                raise ValueError(
                    f"WorldConfig.{field_name}={value} does not fit on the town's lanes"
                )
            if agent.convoy_leader is ego and agent.route[0] != ego.route[0]:
                agent.convoy_leader = None  # no room behind the ego: placed elsewhere
            agent.v = float(rng.uniform(0.0, 0.6)) * min(agent.desired_speed, 8.0)
            self.agents.append(agent)
