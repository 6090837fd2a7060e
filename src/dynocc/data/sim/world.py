"""The simulated world: a procedural town, its traffic and pedestrians, and the ego vehicle.

``World(config, seed)`` builds the town from ``seed`` and the traffic from ``traffic_seed``
(default: ``seed``), so one town can host many different traffic situations. Each
``step(dt_s)`` advances every agent; ``scene()`` returns the LiDAR-visible geometry at the
current instant (static structures plus actors, not the ego) and ``ego_pose()`` the ego's
world-from-vehicle transform.

Frames: world x east, y north, z up (metres). Vehicle frame (Waymo convention): origin on
the ground below the middle of the rear axle, x forward, y left, z up; the ego's footprint
is x in [-0.8, 4.371] m, y in [-1, 1] m.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from dynocc.data.frame import ObjectClass
from dynocc.data.sim.actors import (
    EGO_TRACK_M,
    EGO_WHEELBASE_M,
    PED_STANDING,
    TRACKING_POINT,
    ActorBoxes,
    Pedestrians,
    Traffic,
    actor_primitives,
)
from dynocc.data.sim.scene import Primitives, Scene, SceneObject
from dynocc.data.sim.town import Town, TownParams, build_town
from dynocc.grids import EGO_FOOTPRINT_X_M, EGO_FOOTPRINT_Y_M  # noqa: F401 (re-exported)

EGO_ROLLING_MPS = 3.0  # the warm-up ends once the ego drives at least this fast, m/s ...
EGO_WAIT_CAP_S = 40.0  # ... or after this many extra seconds of waiting


@dataclass
class WorldConfig:
    """Knobs of the simulated world (lengths in metres, speeds in m/s, rates per second).

    Town: ``blocks_x x blocks_y`` blocks of ``block_size_m`` (centreline to centreline),
    ``lanes_per_direction`` (1 or 2) lanes of ``lane_width_m`` (the avenues, the middle grid
    line of each axis, the horizontal one only where it does not cross the vertical one:
    ``avenue_lanes_per_direction`` lanes of ``avenue_lane_width_m`` each side of a raised
    median of ``avenue_median_width_m``, 0 for none), a parking strip of
    ``parking_width_m`` at each curb, sidewalks of ``sidewalk_width_m`` behind curbs of
    ``curb_height_min_m`` to ``curb_height_max_m`` (per road side), sidewalk cross-slopes of
    ``sidewalk_cross_slope_min`` to ``..._max``, driveway ramps every ``driveway_spacing_m``
    on average, the carriageway up to ``road_fall_m`` lower where the road falls away (the
    sidewalk at most ``max_sidewalk_rise_m`` above it); grid corners are curves of ``curve_radius_m``; ``num_dead_ends``
    cul-de-sac stubs of ``dead_end_length_m``; a share ``signal_probability`` of the
    4-way junctions has traffic lights (the others are all-way stops; T junctions give way
    to the through road). Terrain: a plane of slope ``terrain_slope`` (random direction,
    0.6-1.2 x) plus bumps of ``terrain_bump_amplitude_m`` over ``terrain_bump_wavelength_m``.

    Traffic: ``num_moving_vehicles`` vehicles (cars, vans, trucks, buses) and
    ``num_cyclists`` cyclists on the lanes, ``num_parked_vehicles`` in the parking strips
    (at most one per parking spot: a larger number fills every spot;
    ``pull_out_rate_per_s`` is the town-wide rate at which one of them pulls out into
    traffic), ``num_pedestrians`` people of whom ``standing_pedestrian_fraction`` stand
    still. ``warmup_s`` seconds are simulated at construction (time then restarts at 0) so
    traffic is already flowing (in steps of 0.2 s), longer while the ego stands still
    (see :meth:`World.warmup`).
    """

    blocks_x: int = 3
    blocks_y: int = 3
    block_size_m: float = 75.0
    lane_width_m: float = 3.5
    sidewalk_width_m: float = 3.0
    curb_height_min_m: float = 0.08
    curb_height_max_m: float = 0.25
    sidewalk_cross_slope_min: float = 0.01
    sidewalk_cross_slope_max: float = 0.03
    driveway_spacing_m: float = 30.0
    road_fall_m: float = 0.12
    max_sidewalk_rise_m: float = 0.3
    heightfield_resolution_m: float = 0.15
    terrain_slope: float = 0.02
    terrain_bump_amplitude_m: float = 0.3
    num_moving_vehicles: int = 30
    num_parked_vehicles: int = 40
    num_pedestrians: int = 50
    num_cyclists: int = 6
    pull_out_rate_per_s: float = 0.05
    ego_max_speed_mps: float = 12.0
    lanes_per_direction: int = 1
    avenue_lanes_per_direction: int = 2
    avenue_median_width_m: float = 1.5
    avenue_lane_width_m: float = 3.2
    parking_width_m: float = 2.3
    curve_radius_m: float = 25.0
    num_dead_ends: int = 2
    dead_end_length_m: float = 45.0
    signal_probability: float = 0.65
    speed_limit_mps: float = 13.9
    terrain_bump_wavelength_m: float = 45.0
    standing_pedestrian_fraction: float = 0.15
    warmup_s: float = 20.0

    def town_params(self) -> TownParams:
        names = {f.name for f in dataclasses.fields(TownParams)}
        return TownParams(**{k: v for k, v in dataclasses.asdict(self).items() if k in names})

    def validate(self) -> None:
        """Raise ``ValueError`` naming the first bad field and its value."""
        ints = (
            "blocks_x",
            "blocks_y",
            "num_moving_vehicles",
            "num_parked_vehicles",
            "num_pedestrians",
            "num_cyclists",
            "lanes_per_direction",
            "avenue_lanes_per_direction",
            "num_dead_ends",
        )
        for name in ints:
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
                raise ValueError(f"WorldConfig.{name}={value!r} must be an integer")
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if f.name not in ints and (
                isinstance(value, bool)
                or not isinstance(value, (int, float, np.number))
                or not math.isfinite(float(value))
            ):
                raise ValueError(f"WorldConfig.{f.name}={value!r} must be a finite number")
        ranges = {
            "num_moving_vehicles": (0, 200),
            "num_parked_vehicles": (0, 1000),
            "num_pedestrians": (0, 400),
            "num_cyclists": (0, 50),
            "pull_out_rate_per_s": (0.0, 10.0),
            "ego_max_speed_mps": (1.0, 15.0),
            "standing_pedestrian_fraction": (0.0, 1.0),
            "warmup_s": (0.0, 600.0),
        }
        for name, (lo, hi) in ranges.items():
            value = getattr(self, name)
            if not lo <= value <= hi:
                raise ValueError(f"WorldConfig.{name}={value!r} is outside [{lo}, {hi}]")
        self.town_params().validate("WorldConfig")


@dataclass
class ActorStates:
    """Everything about the actors at one instant (for labels, tests and debugging).

    ``boxes`` holds the label boxes (see :class:`~dynocc.data.sim.actors.ActorBoxes`);
    per actor (``N`` rows): ``speed`` (m/s, of the box centre over ground), ``parked``,
    ``merging`` (pulling out of a parking spot), ``parking`` (driving into one),
    ``standing`` (pedestrian who never
    walks), ``rear_axle_xy`` ``(N, 2)`` (vehicles and cyclists; box centre for
    pedestrians), ``lane_offset`` (intended offset right of the lane centreline: 0.9 for
    cyclists, 0 for vehicles, NaN for pedestrians and parked vehicles),
    ``lane_point_xy`` ``(N, 2)`` (the point of a lane agent that its controller keeps on
    the lane centreline plus ``lane_offset``: ``TRACKING_POINT x wheelbase`` ahead of the
    rear axle; NaN for others) and ``desired_speed`` (m/s; walking speed for pedestrians).
    """

    boxes: ActorBoxes
    speed: np.ndarray
    parked: np.ndarray
    merging: np.ndarray
    parking: np.ndarray
    standing: np.ndarray
    rear_axle_xy: np.ndarray
    lane_offset: np.ndarray
    lane_point_xy: np.ndarray
    desired_speed: np.ndarray


class World:
    """Town, traffic, pedestrians and ego, advanced in time by :meth:`step`.

    Args:
        config: the knobs (validated here).
        seed: town seed; also the traffic seed unless ``traffic_seed`` is given.
        traffic_seed: seed of vehicles, cyclists, pedestrians and the ego's route.
    Everything is deterministic given ``(config, seed, traffic_seed)``.
    """

    def __init__(
        self, config: WorldConfig | None = None, seed: int = 0, traffic_seed: int | None = None
    ):
        self.config = config if config is not None else WorldConfig()
        self.config.validate()
        self.town_seed = int(seed)
        self.traffic_seed = int(seed if traffic_seed is None else traffic_seed)
        self.town: Town = build_town(self.config.town_params(), self.town_seed)
        traffic_ss, ego_ss, ped_ss = np.random.SeedSequence([self.traffic_seed, 0x5EED]).spawn(3)
        self.traffic = Traffic(
            self.town,
            self.config,
            np.random.default_rng(traffic_ss),
            np.random.default_rng(ego_ss),
            1,
        )
        self.pedestrians = Pedestrians(
            self.town, self.config, np.random.default_rng(ped_ss), self.traffic._next_track_id
        )
        self._clock_s = 0.0
        self._time_origin_s = 0.0
        self._cache_key = None
        self._cache_boxes: ActorBoxes | None = None
        self._static_objects = list(self.town.static_objects)
        if self.config.warmup_s > 0:
            self.warmup(self.config.warmup_s)

    # ---- time -------------------------------------------------------------------------

    @property
    def time_s(self) -> float:
        """Seconds since the end of the last warm-up (or construction)."""
        return self._clock_s - self._time_origin_s

    def step(self, dt_s: float) -> None:
        """Advance every agent and the ego by ``dt_s`` seconds (0 < dt_s <= 0.5)."""
        if not 0.0 < dt_s <= 0.5:
            raise ValueError(f"dt_s={dt_s!r} must be in (0, 0.5]")
        crossing = self.pedestrians.crossing()
        self.traffic.step(dt_s, self._clock_s, crossing)
        agents = self.traffic.agents
        centers = np.array([a.box_center_xy() for a in agents]).reshape(-1, 2)
        yaws = np.array([a.yaw for a in agents])
        halves = np.array([(a.length / 2, a.width / 2) for a in agents]).reshape(-1, 2)
        self.pedestrians.step(dt_s, self._clock_s, self.traffic, centers, yaws, halves)
        self._clock_s += dt_s

    def warmup(
        self, seconds: float, dt_s: float = 0.2, until_ego_moving_s: float = EGO_WAIT_CAP_S
    ) -> None:
        """Simulate ``seconds`` so traffic is flowing, then restart ``time_s`` at 0.

        If the ego is then standing (slower than ``EGO_ROLLING_MPS``: at a red light, in a
        queue), keep simulating until it rolls again, for at most ``until_ego_moving_s``
        more seconds, so a recording rarely starts with a long wait at a junction.
        """
        for _ in range(int(round(seconds / dt_s))):
            self.step(dt_s)
        extra_s = 0.0
        while self.ego.v < EGO_ROLLING_MPS and extra_s < until_ego_moving_s:
            self.step(dt_s)
            extra_s += dt_s
        self._time_origin_s = self._clock_s

    # ---- ego --------------------------------------------------------------------------

    @property
    def ego(self):
        return self.traffic.agents[0]

    @property
    def ego_speed_mps(self) -> float:
        return float(self.ego.v)

    def ego_pose(self) -> np.ndarray:
        """``(4, 4)`` float64 world-from-vehicle transform of the ego.

        Position: rear-axle centre on the ground (z: mean terrain height under the rear
        wheels); yaw from the bicycle model; pitch and roll from the terrain heights
        under the four wheels (wheelbase 3.0 m, track 1.7 m).
        """
        e = self.ego
        c, s = math.cos(e.yaw), math.sin(e.yaw)
        half_track = 0.5 * EGO_TRACK_M
        wx = np.array([0.0, 0.0, EGO_WHEELBASE_M, EGO_WHEELBASE_M])
        wy = np.array([half_track, -half_track, half_track, -half_track])
        h = self.town.heightfield.height_at(e.x + c * wx - s * wy, e.y + s * wx + c * wy).astype(
            np.float64
        )
        rear_left, rear_right, front_left, front_right = h
        pitch = -math.atan2(
            0.5 * (front_left + front_right - rear_left - rear_right), EGO_WHEELBASE_M
        )
        roll = math.atan2(0.5 * (rear_left + front_left - rear_right - front_right), EGO_TRACK_M)
        cp, sp = math.cos(pitch), math.sin(pitch)
        cr, sr = math.cos(roll), math.sin(roll)
        rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        ry = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
        rx = np.array([[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]])
        pose = np.eye(4)
        pose[:3, :3] = rz @ ry @ rx
        pose[:3, 3] = (e.x, e.y, 0.5 * (rear_left + rear_right))
        return pose

    def ego_velocity(self) -> np.ndarray:
        """``(3,)`` world velocity of the ego's rear-axle origin, m/s."""
        e = self.ego
        vx, vy = e.v * math.cos(e.yaw), e.v * math.sin(e.yaw)
        g = self.town.terrain_shape.gradient_at(e.x, e.y)
        return np.array([vx, vy, g[0] * vx + g[1] * vy])

    # ---- actors -----------------------------------------------------------------------

    def _actor_boxes(self) -> ActorBoxes:
        key = self._clock_s
        if self._cache_key == key and self._cache_boxes is not None:
            return self._cache_boxes
        agents = self.traffic.agents[1:]
        parked = self.traffic.parked
        people = self.pedestrians.people
        kinds = [a.kind for a in agents] + [p.kind for p in parked] + ["pedestrian"] * len(people)
        n = len(kinds)
        class_id = np.array(
            [a.class_id for a in agents]
            + [int(ObjectClass.VEHICLE)] * len(parked)
            + [int(ObjectClass.PEDESTRIAN)] * len(people),
            dtype=np.int64,
        )
        track_id = np.array(
            [a.track_id for a in agents]
            + [p.track_id for p in parked]
            + [p.track_id for p in people],
            dtype=np.int64,
        )
        size = np.array(
            [(a.length, a.width, a.height) for a in agents]
            + [(p.length, p.width, p.height) for p in parked]
            + [(p.length, p.width, p.height) for p in people],
            dtype=np.float64,
        ).reshape(n, 3)
        ro = np.array(
            [a.rear_overhang for a in agents]
            + [p.rear_overhang for p in parked]
            + [0.0] * len(people)
        )
        wb = np.array(
            [a.wheelbase for a in agents] + [p.wheelbase for p in parked] + [0.0] * len(people)
        )
        axle_x = np.array([a.x for a in agents] + [p.x for p in parked] + [p.x for p in people])
        axle_y = np.array([a.y for a in agents] + [p.y for p in parked] + [p.y for p in people])
        heading = np.array(
            [a.yaw for a in agents] + [p.yaw for p in parked] + [p.heading for p in people]
        )
        speed = np.array([a.v for a in agents] + [0.0] * len(parked) + [0.0] * len(people))
        yaw_rate = np.array([a.yaw_rate for a in agents] + [0.0] * (len(parked) + len(people)))
        forward = 0.5 * size[:, 0] - ro
        forward[len(agents) + len(parked) :] = 0.0
        cos, sin = np.cos(heading), np.sin(heading)
        cx = axle_x + forward * cos
        cy = axle_y + forward * sin
        vx = speed * cos - yaw_rate * forward * sin
        vy = speed * sin + yaw_rate * forward * cos
        k0 = len(agents) + len(parked)
        vx[k0:] = [p.vx for p in people]
        vy[k0:] = [p.vy for p in people]
        ground = self.town.heightfield.height_at(cx, cy).astype(np.float64)
        grad = self.town.terrain_shape.gradient_at(cx, cy).reshape(n, 2)
        vz = grad[:, 0] * vx + grad[:, 1] * vy
        boxes = ActorBoxes(
            kind=kinds,
            class_id=class_id,
            track_id=track_id,
            center=np.stack([cx, cy, ground + 0.5 * size[:, 2]], axis=1).reshape(n, 3),
            size=size,
            heading=heading,
            velocity=np.stack([vx, vy, vz], axis=1).reshape(n, 3),
            rear_overhang=ro,
            wheelbase=wb,
        )
        self._cache_key = key
        self._cache_boxes = boxes
        return boxes

    def actor_states(self) -> ActorStates:
        """Label boxes plus behaviour flags of every actor (not the ego)."""
        boxes = self._actor_boxes()
        agents = self.traffic.agents[1:]
        parked = self.traffic.parked
        people = self.pedestrians.people
        n_a, n_p = len(agents), len(parked)
        n = len(boxes.kind)
        flag = np.zeros(n, dtype=bool)
        parked_flag = flag.copy()
        parked_flag[n_a : n_a + n_p] = True
        merging = flag.copy()
        merging[:n_a] = [a.merge_offset > 0.0 for a in agents]
        parking = flag.copy()
        parking[:n_a] = [a.park_lane >= 0 for a in agents]
        standing = flag.copy()
        standing[n_a + n_p :] = [p.state == PED_STANDING for p in people]
        rear_axle = np.array(
            [(a.x, a.y) for a in agents]
            + [(p.x, p.y) for p in parked]
            + [(p.x, p.y) for p in people]
        ).reshape(n, 2)
        lane_offset = np.full(n, np.nan)
        lane_offset[:n_a] = [a.lateral for a in agents]
        lane_point = np.full((n, 2), np.nan)
        if n_a:
            ahead = TRACKING_POINT * np.array([a.wheelbase for a in agents])
            yaw = np.array([a.yaw for a in agents])
            lane_point[:n_a] = rear_axle[:n_a] + ahead[:, None] * np.stack(
                [np.cos(yaw), np.sin(yaw)], axis=1
            )
        desired = np.array(
            [a.desired_speed for a in agents] + [0.0] * n_p + [p.v_des for p in people]
        )
        speed = np.linalg.norm(boxes.velocity[:, :2], axis=1)
        return ActorStates(
            boxes,
            speed,
            parked_flag,
            merging,
            parking,
            standing,
            rear_axle,
            lane_offset,
            lane_point,
            desired,
        )

    # ---- scene ------------------------------------------------------------------------

    def scene(self) -> Scene:
        """Terrain, primitives and object table at the current instant.

        ``scene.objects`` lists the static structures first (``ObjectClass.UNKNOWN``,
        ``track_id=-1``, not labelled), then the moving vehicles and cyclists, the parked
        vehicles and the pedestrians (labelled). The ego is not part of the scene.
        """
        boxes = self._actor_boxes()
        first = len(self._static_objects)
        parts = actor_primitives(boxes, first)
        static = self.town.static_primitives
        names = list(Primitives.__dataclass_fields__)
        fields = {}
        for k, name in enumerate(names):
            arrays = [getattr(static, name)] + parts[k]
            fields[name] = np.concatenate(arrays).astype(getattr(static, name).dtype, copy=False)
        primitives = Primitives(**fields)
        objects = list(self._static_objects)
        for i in range(len(boxes.kind)):
            objects.append(
                SceneObject(
                    kind=boxes.kind[i],
                    class_id=int(boxes.class_id[i]),
                    track_id=int(boxes.track_id[i]),
                    center=boxes.center[i],
                    size=boxes.size[i],
                    heading=float(boxes.heading[i]),
                    velocity=boxes.velocity[i],
                    labelled=True,
                )
            )
        return Scene(terrain=self.town.heightfield, primitives=primitives, objects=objects)
