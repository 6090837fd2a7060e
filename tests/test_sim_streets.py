"""The simulated town's streets: curbs and sidewalks of real variety, surface labels, a
clear carriageway, city-street density, and byte-identical archives from one seed."""

from __future__ import annotations

import numpy as np
import pytest
from omegaconf import OmegaConf

from dynocc.config import validate_config
from dynocc.config.compose import compose_conf
from dynocc.data import archive
from dynocc.data.frame import Surface
from dynocc.data.sim.source import simulate_segment
from dynocc.data.sim.town import build_town
from dynocc.data.sim.town.curbs import ISLAND_RADIUS_M
from dynocc.data.sim.world import World, WorldConfig

TOWN = WorldConfig().town_params()


@pytest.fixture(scope="module")
def town():
    return build_town(TOWN, 7)


def _mid_block_profiles(town, offsets_m):
    """Heights minus the smooth terrain at ``offsets_m`` (metres beyond each road's curb,
    negative on the road) across the middle of every road, both sides:
    ``(2 * roads, len(offsets_m))``."""
    rows = []
    for road in town.roads:
        line = road.centreline
        p = line.points_at(np.array([line.length / 2]))[0]
        t = line.tangents_at(np.array([line.length / 2]))[0]
        n = np.array([-t[1], t[0]])
        for side in (1, -1):
            across = road.half_width_m + np.asarray(offsets_m)
            xy = p[None, :] + side * across[:, None] * n[None, :]
            h = town.heightfield.height_at(xy[:, 0], xy[:, 1])
            rows.append(h - town.terrain_shape.height(xy[:, 0], xy[:, 1]))
    return np.array(rows)


def test_curb_heights_cross_slopes_and_falls_are_in_range(town):
    sw = TOWN.sidewalk_width_m
    # Past the 1.2 m ramp zone a sidewalk is the curb plus its cross-slope; the road is
    # its own fall below the smooth terrain.
    prof = _mid_block_profiles(town, [-1.0, 1.4, 2.9])
    road, near, far = prof[:, 0], prof[:, 1], prof[:, 2]
    slope = (far - near) / 1.5
    curb = near - 1.4 * slope
    assert np.all((slope > 0.01 - 2e-3) & (slope < 0.03 + 2e-3)), slope
    assert np.all((curb > 0.08 - 5e-3) & (curb < 0.25 + 5e-3)), curb
    assert np.ptp(curb) > 0.06  # real variety, not one curb height everywhere
    assert np.all((road <= 1e-4) & (road > -TOWN.road_fall_m - 1e-3)), road
    assert np.all(curb - road < TOWN.max_sidewalk_rise_m + 5e-3)
    assert sw > 2.0


def test_driveway_ramps_lower_the_curb(town):
    surface = town.heightfield.surface
    assert surface is not None and set(np.unique(surface)) == {1, 2, 3}
    # Walk every road's curb: the step from road to sidewalk drops to a lip at ramps.
    steps = []
    for road in town.roads:
        hw = road.half_width_m
        line = road.centreline
        s = np.linspace(25.0, line.length - 25.0, max(2, int(line.length - 50.0)))
        p = line.points_at(s)
        t = line.tangents_at(s)
        n = np.stack([-t[:, 1], t[:, 0]], axis=1)
        for side in (1, -1):
            a = p + side * (hw - 0.2) * n
            b = p + side * (hw + 0.2) * n
            hf = town.heightfield
            steps.append(hf.height_at(b[:, 0], b[:, 1]) - hf.height_at(a[:, 0], a[:, 1]))
    steps = np.concatenate(steps)
    assert np.mean(steps < 0.06) > 0.02  # ramps and curb cuts exist ...
    assert np.mean(steps > 0.08) > 0.6  # ... but most of the curb is a real step


def test_surface_labels_and_turning_circle_island(town):
    hf = town.heightfield
    hw = TOWN.half_road_width_m
    road = next(r for r in town.roads if r.median_width_m == 0.0)
    p = road.centreline.points_at(np.array([road.centreline.length / 2]))[0]
    t = road.centreline.tangents_at(np.array([road.centreline.length / 2]))[0]
    n = np.array([-t[1], t[0]])
    xy = p + np.array([0.0, hw - 0.5, hw + 1.5, hw + TOWN.sidewalk_width_m + 3.0])[:, None] * n
    labels = hf.surface_at(xy[:, 0], xy[:, 1]).tolist()
    assert labels == [Surface.ROAD, Surface.ROAD, Surface.SIDEWALK, Surface.TERRAIN]
    dead_ends = [r for r in town.roads if r.dead_end_centre is not None]
    assert dead_ends
    c = dead_ends[0].dead_end_centre
    inside = hf.surface_at(np.array([c[0]]), np.array([c[1]]))[0]
    ring = c + (ISLAND_RADIUS_M + 1.5) * np.array([1.0, 0.0])
    assert inside == Surface.SIDEWALK
    assert hf.surface_at(np.array([ring[0]]), np.array([ring[1]]))[0] == Surface.ROAD


def test_nothing_stands_on_the_carriageway(town):
    hf = town.heightfield
    prims = town.static_primitives
    ground = hf.height_at(prims.box_center[:, 0], prims.box_center[:, 1])
    low = prims.box_center[:, 2] - 0.5 * prims.box_size[:, 2] < ground + 4.0  # not mast arms
    c, s = np.cos(prims.box_yaw), np.sin(prims.box_yaw)
    for du, dv in ((1, 1), (1, -1), (-1, 1), (-1, -1)):
        u = du * 0.5 * prims.box_size[:, 0]
        v = dv * 0.5 * prims.box_size[:, 1]
        x = prims.box_center[:, 0] + c * u - s * v
        y = prims.box_center[:, 1] + s * u + c * v
        assert not np.any(low & (hf.surface_at(x, y) == Surface.ROAD))
    cyl = prims.cyl_center_xy
    assert not np.any(hf.surface_at(cyl[:, 0], cyl[:, 1]) == Surface.ROAD)


def test_the_ego_drives_on_the_road():
    world = World(WorldConfig(warmup_s=0.0, num_pedestrians=10), seed=7)
    for _ in range(150):
        world.step(0.2)
        pose = world.ego_pose()
        corners = np.array([[-0.8, -1.0], [-0.8, 1.0], [4.37, -1.0], [4.37, 1.0]])
        xy = corners @ pose[:2, :2].T + pose[:2, 3]
        labels = world.town.heightfield.surface_at(xy[:, 0], xy[:, 1])
        assert np.all(labels == Surface.ROAD), (world.time_s, labels)


INDEX = 6  # a segment with traffic moving near the ego in its first second
SHORT = ["data.sim.frames_per_segment=10", "data.sim.world.warmup_s=10"]


def _sim_cfg():
    return OmegaConf.to_object(validate_config(compose_conf(SHORT)).data.sim)


def test_a_short_segment_is_as_dense_as_a_city_street():
    """Occupied and dynamic cells of the 128 x 128 grid at 1/3 m, from the labels: inside
    the bands of a real downtown street (occupied 6 to 14 %, dynamic 0.4 to 1.2 %)."""
    occupied, dynamic = [], []
    for frame in simulate_segment(_sim_cfg(), seed=0, index=INDEX):
        assert np.array_equal(frame.ground, frame.surface != Surface.NONE)
        p = frame.points
        keep = (np.abs(p[:, 0]) < 64 / 3) & (np.abs(p[:, 1]) < 64 / 3) & (p[:, 2] < 3.0)
        cells = np.floor((p[:, :2] + 64 / 3) * 3).astype(int)
        cell_id = cells[:, 0] * 128 + cells[:, 1]
        occupied.append(np.unique(cell_id[keep & ~frame.ground]).size / 128**2)
        dynamic.append(np.unique(cell_id[keep & frame.moving]).size / 128**2)
    assert 0.06 < np.mean(occupied) < 0.14, np.mean(occupied)
    assert 0.004 < np.mean(dynamic) < 0.012, np.mean(dynamic)


def test_same_seed_same_archive_bytes(tmp_path):
    cfg = _sim_cfg()
    cfg.frames_per_segment = 3
    paths = [tmp_path / "a.npz", tmp_path / "b.npz"]
    for path in paths:
        archive.write_segment(simulate_segment(cfg, seed=3, index=1), path)
    assert paths[0].read_bytes() == paths[1].read_bytes()
    frames = list(archive.read_segment(paths[0]))
    assert all(f.surface is not None and f.surface.dtype == np.int8 for f in frames)


def test_facade_clutter_stands_in_front_of_the_wall_clear_of_the_path():
    """Every facade item lies in the facade zone: between the pedestrian path and the
    building line, never on the road or the walking line."""
    from dynocc.data.sim.town.facade_clutter import FACADE_MIX, FACADE_ZONE_M

    town = build_town(TOWN, 7)
    kinds = {name for name, _, _ in FACADE_MIX}
    clutter = [o for o in town.static_objects if o.kind in kinds and o.kind != "planter"]
    assert len(clutter) > 50
    xy = np.array([o.center[:2] for o in clutter])
    labels = town.heightfield.surface_at(xy[:, 0], xy[:, 1])
    assert not np.any(labels == Surface.ROAD)
    building_line = TOWN.half_road_width_m + TOWN.sidewalk_width_m
    line_pts = np.concatenate(
        [r.centreline.points_at(np.linspace(0.0, r.centreline.length, 2000)) for r in town.roads]
    )
    dist = np.linalg.norm(xy[:, None, :] - line_pts[None, :, :], axis=2).min(axis=1)
    assert np.all(dist > building_line - FACADE_ZONE_M - 0.05), dist
    assert np.all(dist > TOWN.pedestrian_offset_m + 0.4), dist


def test_followers_start_behind_the_ego_and_take_its_turns():
    world = World(WorldConfig(warmup_s=0.0), seed=5)
    ego = world.ego
    followers = [a for a in world.traffic.agents if a.convoy_leader is ego]
    assert followers
    for agent in followers:
        assert agent.route[0] == ego.route[0] and agent.s < ego.s - ego.rear_overhang
        assert agent.desired_speed > ego.desired_speed
        # Where the follower's planned route meets the ego's, it continues the same way.
        shared = [r for r in agent.route if r in ego.route[:-1]]
        for seg in shared[:-1]:
            k = agent.route.index(seg)
            assert agent.route[k + 1] == ego.route[ego.route.index(seg) + 1]


def test_warmup_ends_with_the_ego_rolling_unless_it_waits_too_long():
    from dynocc.data.sim.world import EGO_ROLLING_MPS, EGO_WAIT_CAP_S

    for seed in (0, 1, 2):
        world = World(WorldConfig(warmup_s=5.0), seed=seed)
        assert world.time_s == 0.0
        waited = world._time_origin_s - 5.0
        assert world.ego.v >= EGO_ROLLING_MPS or waited >= EGO_WAIT_CAP_S - 1e-6


def _give_way_junction(major_v, minor_wait_s, major_dist=40.0):
    """A priority junction with two conflicting movements: 0 on the major road (rank 1),
    1 from the minor arm (rank 0); both exits empty, no pedestrians, nothing committed."""
    from types import SimpleNamespace as NS

    from dynocc.data.sim.actors.right_of_way import RightOfWayMixin
    from dynocc.data.sim.town import CONTROL_PRIORITY

    class Rules(RightOfWayMixin):
        pass

    rules = Rules()
    conflicts = np.array([[False, True], [True, False]])
    rules.junctions = [NS(control=CONTROL_PRIORITY, conflicts=conflicts, big_conflicts=conflicts)]
    conn = dict(crosswalks=(), entry_arm=0)
    rules.segments = [
        NS(movement=0, rank=1, exit_lane=2, **conn),
        NS(movement=1, rank=0, exit_lane=3, **conn),
        NS(length=60.0),
        NS(length=60.0),
    ]
    rules.commits = [dict()]
    rules._primary = {}
    agent = dict(ns_junction=0, control_ok=True, queue_head=True, length=4.5, b_comf=2.0)
    major = NS(track_id=1, ns_connector=0, v=major_v, ns_dist=major_dist, stopped_time=0.0, **agent)
    minor = NS(track_id=2, ns_connector=1, v=0.0, ns_dist=0.5, stopped_time=minor_wait_s, **agent)
    if major_v == 0.0:
        major.stopped_time, major.ns_dist = 20.0, 0.5
    rules._approaching = [[major, minor]]
    return rules, major, minor


def test_give_way_deadlock_breakers():
    # A fresh wait at the minor arm gives way to an approaching major-road car.
    rules, major, minor = _give_way_junction(major_v=10.0, minor_wait_s=2.0)
    assert not rules._may_enter(minor, set()) and rules._may_enter(major, set())
    # After a long wait the minor head takes the right of way; the major car can still
    # stop comfortably 40 m out, so it yields.
    rules, major, minor = _give_way_junction(major_v=10.0, minor_wait_s=12.0)
    assert rules._may_enter(minor, set()) and not rules._may_enter(major, set())
    # A major car too close to stop keeps its right of way even then.
    rules, major, minor = _give_way_junction(major_v=10.0, minor_wait_s=12.0, major_dist=8.0)
    assert not rules._may_enter(minor, set()) and rules._may_enter(major, set())
    # A major-road car standing at its line, held up by its full exit lane, is no gap to
    # wait for (and takes no right of way by its long wait).
    from types import SimpleNamespace as NS

    rules, major, minor = _give_way_junction(major_v=0.0, minor_wait_s=1.0)
    rules._primary = {2: [NS(s=2.0, rear_overhang=1.0)]}
    assert rules._may_enter(minor, set()) and not rules._may_enter(major, set())


def _avenues(town):
    return [r for r in town.roads if r.median_width_m > 0.0]


def test_avenues_have_two_lanes_per_direction_and_a_raised_median(town):
    avenues = _avenues(town)
    axes = {int(abs(r.centreline.directions[0][0]) > 0.5) for r in avenues}
    assert len(avenues) >= 4 and axes == {0, 1}  # one avenue along each axis
    assert all(r.lanes_per_direction == 1 for r in town.roads if r.median_width_m == 0.0)
    hf = town.heightfield
    w = TOWN.avenue_lane_width_m
    for road in avenues:
        assert road.lanes_per_direction == 2 and road.median_width_m == TOWN.avenue_median_width_m
        assert road.lane_width_m == w
        assert road.half_width_m == pytest.approx(TOWN.avenue_half_width_m)
        line = road.centreline
        mid = np.array([line.length / 2])
        p, t = line.points_at(mid)[0], line.tangents_at(mid)[0]
        n = np.array([-t[1], t[0]])
        for lanes in (road.forward_lanes, road.backward_lanes):
            segs = [town.segments[k] for k in lanes]
            assert [s.lane_index for s in segs] == [0, 1]
            for s in segs:  # lane centres beyond half the median, one lane width apart
                q = s.centreline.points_at(np.array([s.length / 2]))[0]
                expected = 0.5 * road.median_width_m + (s.lane_index + 0.5) * w
                assert abs(np.dot(q - p, n)) == pytest.approx(expected, abs=0.05)
        # Mid-block: a curbed median 10-15 cm above the lanes, labelled sidewalk.
        xy = p + np.array([0.0, 0.3, 2.5, 6.0, -2.5, -6.0])[:, None] * n
        h = hf.height_at(xy[:, 0], xy[:, 1])
        labels = hf.surface_at(xy[:, 0], xy[:, 1])
        assert labels[0] == labels[1] == Surface.SIDEWALK
        assert np.all(labels[2:] == Surface.ROAD)
        lane_h = 0.5 * (h[2] + h[4])
        assert 0.08 < h[0] - lane_h < 0.17 and 0.08 < h[1] - lane_h < 0.17
        # The median ends before the stop line: the junction stays open.
        setback = town.junctions[road.start_junction].stop_setback_m
        end = line.points_at(np.array([setback - 1.0]))[0]
        assert hf.surface_at(end[:1], end[1:])[0] == Surface.ROAD
    # Turns: left from the inner lane, right from the curb lane of a two-lane approach.
    for junction in town.junctions:
        for k in junction.movements:
            c = town.segments[k]
            lanes_in = junction.arms[c.entry_arm].incoming
            if len(lanes_in) == 2:
                assert c.turn != "left" or c.entry_lane == lanes_in[0]
                assert c.turn != "right" or c.entry_lane == lanes_in[1]
            lanes_out = junction.arms[c.exit_arm].outgoing
            if c.turn == "right":
                assert c.exit_lane == lanes_out[-1]


def test_vehicles_on_an_avenue_use_both_lanes():
    world = World(WorldConfig(warmup_s=0.0, num_pedestrians=0), seed=7)
    town = world.town
    on_lane = {0: 0, 1: 0}
    for _ in range(60):
        world.step(0.25)
        for agent in world.traffic.agents:
            seg = town.segments[agent.route[0]]
            if seg.kind == "lane" and town.roads[seg.road].lanes_per_direction == 2:
                on_lane[seg.lane_index] += 1
    assert on_lane[0] > 50 and on_lane[1] > 50, on_lane


def test_a_median_s_returns_are_labelled_and_removed_as_ground(town):
    """A sweep from the curb lane of an avenue over the town's own ground: the returns on
    the raised median are labelled sidewalk and ground removal keeps them as ground."""
    from synthetic import Scene, cast_sweep

    from dynocc.grids.ground import segment_ground_mrf

    hf = town.heightfield
    road = _avenues(town)[0]
    line = road.centreline
    mid = np.array([line.length / 2])
    t = line.tangents_at(mid)[0]
    n = np.array([-t[1], t[0]])
    # The sensor's vehicle frame: x along the road, y to the left, over the right inner lane.
    origin = line.points_at(mid)[0] - (0.5 * road.median_width_m + 0.5 * road.lane_width_m) * n

    def to_world(x, y):
        x, y = np.asarray(x, float), np.asarray(y, float)
        return origin[0] + x * t[0] + y * n[0], origin[1] + x * t[1] + y * n[1]

    z0 = float(hf.height_at(*[np.array([v]) for v in origin])[0])

    class TownGround:
        def height(self, x, y):
            return hf.height_at(*to_world(x, y)) - z0

    cloud = cast_sweep(Scene(TownGround()), np.random.default_rng(0), azimuth_steps=1024)
    x, y = cloud.points[:, 0].astype(float), cloud.points[:, 1].astype(float)
    wx, wy = to_world(x, y)
    labels = hf.surface_at(wx, wy)
    ground = segment_ground_mrf(cloud.points)
    centre_y = 0.5 * road.median_width_m + 0.5 * road.lane_width_m
    on_median = (np.abs(y - centre_y) < 0.5 * road.median_width_m - 0.15) & (np.abs(x) < 20.0)
    assert on_median.sum() > 300
    assert np.mean(labels[on_median] == Surface.SIDEWALK) > 0.95
    assert ground[on_median].mean() > 0.99
    assert ground[np.hypot(x, y) < 30.0].mean() > 0.99
