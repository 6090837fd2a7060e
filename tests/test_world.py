"""Properties of the procedural town, its traffic and the ego (dynocc.data.sim.world)."""

from __future__ import annotations

import time

import numpy as np
import pytest

from dynocc.data.frame import ObjectClass, check_rigid
from dynocc.data.sim.actors import PED_CROSSING, PED_STANDING
from dynocc.data.sim.world import EGO_FOOTPRINT_X_M, EGO_FOOTPRINT_Y_M, World, WorldConfig

DT = 0.1
RUN_STEPS = 600  # one simulated minute

SMALL = dict(
    blocks_x=2,
    blocks_y=2,
    block_size_m=70.0,
    num_moving_vehicles=8,
    num_parked_vehicles=10,
    num_pedestrians=12,
    num_cyclists=2,
    warmup_s=0.0,
)


def _box_corners(center_xy: np.ndarray, size_lw: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """``(N, 4, 2)`` corners of oriented rectangles."""
    c, s = np.cos(yaw), np.sin(yaw)
    hl, hw = size_lw[:, 0] / 2, size_lw[:, 1] / 2
    local = np.stack(
        [
            np.stack([hl, hw], -1),
            np.stack([hl, -hw], -1),
            np.stack([-hl, -hw], -1),
            np.stack([-hl, hw], -1),
        ],
        axis=1,
    )
    rot = np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], axis=1)  # (N, 2, 2)
    return np.einsum("nij,nkj->nki", rot, local) + center_xy[:, None, :]


def _pair_penetration(corners_a: np.ndarray, corners_b: np.ndarray) -> np.ndarray:
    """Separating-axis overlap depth of rectangle pairs (``(P, 4, 2)`` each), metres."""
    edges = np.concatenate(
        [corners_a[:, 1:3] - corners_a[:, 0:2], corners_b[:, 1:3] - corners_b[:, 0:2]], axis=1
    )
    axes = edges / np.linalg.norm(edges, axis=-1, keepdims=True)  # (P, 4, 2)
    pa = np.einsum("pak,pck->pac", axes, corners_a)  # (P, 4 axes, 4 corners)
    pb = np.einsum("pak,pck->pac", axes, corners_b)
    overlap = np.minimum(pa.max(-1), pb.max(-1)) - np.maximum(pa.min(-1), pb.min(-1))
    return overlap.min(axis=1)


def _ego_box(world: World):
    pose = world.ego_pose()
    length = EGO_FOOTPRINT_X_M[1] - EGO_FOOTPRINT_X_M[0]
    width = EGO_FOOTPRINT_Y_M[1] - EGO_FOOTPRINT_Y_M[0]
    forward = pose[:2, 0] / np.linalg.norm(pose[:2, 0])
    centre = pose[:2, 3] + forward * (EGO_FOOTPRINT_X_M[0] + length / 2)
    return centre, np.array([length, width]), float(np.arctan2(forward[1], forward[0]))


@pytest.fixture(scope="module")
def minute():
    """One simulated minute of the default world, recorded every step."""
    config = WorldConfig(warmup_s=5.0)
    world = World(config, seed=7)
    initial_scene = world.scene()
    states, poses, ego_speeds, ego_boxes, ped_states = [], [], [], [], []
    for _ in range(RUN_STEPS):
        world.step(DT)
        states.append(world.actor_states())
        poses.append(world.ego_pose())
        ego_speeds.append(world.ego_speed_mps)
        ego_boxes.append(_ego_box(world))
        ped_states.append([p.state for p in world.pedestrians.people])
    return dict(
        world=world,
        config=config,
        initial_scene=initial_scene,
        states=states,
        poses=poses,
        ego_speeds=np.array(ego_speeds),
        ego_boxes=ego_boxes,
        ped_states=np.array(ped_states),
    )


def test_config_validation_names_the_field():
    for kwargs, name in [
        (dict(blocks_x=1), "blocks_x"),
        (dict(num_cyclists=-1), "num_cyclists"),
        (dict(ego_max_speed_mps=20.0), "ego_max_speed_mps"),
        (dict(block_size_m=30.0), "block_size_m"),
        (dict(heightfield_resolution_m=0.0), "heightfield_resolution_m"),
        (dict(num_moving_vehicles=2.5), "num_moving_vehicles"),
    ]:
        with pytest.raises(ValueError, match=name):
            WorldConfig(**kwargs).validate()
    WorldConfig().validate()


def test_determinism_and_seeds():
    config = WorldConfig(**SMALL)
    a, b = World(config, seed=11), World(config, seed=11)
    for _ in range(40):
        a.step(DT)
        b.step(DT)
    sa, sb = a.scene(), b.scene()
    for name in sa.primitives.__dataclass_fields__:
        assert np.array_equal(getattr(sa.primitives, name), getattr(sb.primitives, name)), name
    assert np.array_equal(sa.terrain.heights, sb.terrain.heights)
    assert [o.track_id for o in sa.objects] == [o.track_id for o in sb.objects]
    assert np.array_equal(a.ego_pose(), b.ego_pose())

    other_town = World(config, seed=12)
    assert not np.array_equal(
        other_town.town.heightfield.heights[:50, :50], a.town.heightfield.heights[:50, :50]
    )
    # Same town, different traffic.
    c = World(config, seed=11, traffic_seed=99)
    for _ in range(40):
        c.step(DT)
    sc = c.scene()
    assert np.array_equal(sc.terrain.heights, sa.terrain.heights)
    assert np.array_equal(c.town.static_primitives.box_center, a.town.static_primitives.box_center)
    labelled_a = np.array([o.center for o in sa.objects if o.labelled])
    labelled_c = np.array([o.center for o in sc.objects if o.labelled])
    assert labelled_a.shape != labelled_c.shape or not np.allclose(labelled_a, labelled_c)


def test_scene_contract_and_counts():
    config = WorldConfig(warmup_s=0.0)
    world = World(config, seed=3)
    scene = world.scene()
    prims = scene.primitives
    n_obj = len(scene.objects)
    for name in ("box_object", "cyl_object", "sph_object"):
        idx = getattr(prims, name)
        assert idx.dtype == np.int32
        assert np.all((idx >= 0) & (idx < n_obj)), name
    assert prims.box_center.shape[1] == 3 and prims.box_size.shape == prims.box_center.shape
    assert prims.cyl_z.shape == (len(prims.cyl_radius), 2) and np.all(
        prims.cyl_z[:, 1] > prims.cyl_z[:, 0]
    )
    assert np.all(prims.box_size > 0) and np.all(prims.sph_radius > 0)
    static_count = (
        len(world.town.static_primitives.box_center)
        + len(world.town.static_primitives.cyl_radius)
        + len(world.town.static_primitives.sph_radius)
    )
    assert 300 < static_count <= 2000

    static = [o for o in scene.objects if not o.labelled]
    labelled = [o for o in scene.objects if o.labelled]
    assert static and all(o.class_id == ObjectClass.UNKNOWN and o.track_id == -1 for o in static)
    kinds = {o.kind for o in static}
    assert {"building", "tree", "street_light", "hedge", "wall"} <= kinds
    tracks = [o.track_id for o in labelled]
    assert (
        len(set(tracks)) == len(tracks) and min(tracks) >= 1
    )  # the ego (track 0) is not in the scene
    counts = {c: sum(o.class_id == c for o in labelled) for c in ObjectClass}
    assert counts[ObjectClass.VEHICLE] == config.num_moving_vehicles + config.num_parked_vehicles
    assert counts[ObjectClass.CYCLIST] == config.num_cyclists
    assert counts[ObjectClass.PEDESTRIAN] == config.num_pedestrians
    states = world.actor_states()
    assert states.parked.sum() == config.num_parked_vehicles
    assert np.all(states.speed[states.parked] == 0.0)
    assert np.all(states.boxes.class_id[states.parked] == ObjectClass.VEHICLE)
    # Every actor has a primitive pointing at its object row.
    used = (
        set(prims.box_object.tolist())
        | set(prims.cyl_object.tolist())
        | set(prims.sph_object.tolist())
    )
    assert all(i in used for i, o in enumerate(scene.objects) if o.labelled)
    # Realistic sizes.
    size = states.boxes.size
    veh = states.boxes.class_id == ObjectClass.VEHICLE
    assert np.all(
        (size[veh, 0] >= 4.0)
        & (size[veh, 0] <= 12.0)
        & (size[veh, 1] >= 1.7)
        & (size[veh, 1] <= 2.6)
    )
    ped = states.boxes.class_id == ObjectClass.PEDESTRIAN
    assert np.all((size[ped, :2] >= 0.45) & (size[ped, :2] <= 0.75)) and np.all(
        (size[ped, 2] > 1.45) & (size[ped, 2] < 2.0)
    )
    cyc = states.boxes.class_id == ObjectClass.CYCLIST
    assert np.all((size[cyc, 0] > 1.6) & (size[cyc, 0] < 2.0))


def test_terrain_curbs_and_memory():
    world = World(WorldConfig(warmup_s=0.0), seed=5)
    town = world.town
    hf = town.heightfield
    assert hf.heights.dtype == np.float32 and hf.heights.nbytes < 100e6
    assert hf.resolution_m == pytest.approx(0.15)
    steps = []
    for road in town.roads:
        hw = road.half_width_m
        line = road.centreline
        mid = line.length / 2
        p = line.points_at(np.array([mid]))[0]
        t = line.tangents_at(np.array([mid]))[0]
        n = np.array([-t[1], t[0]])
        for side in (1, -1):
            road_pt = p + side * (hw - 0.4) * n
            walk_pt = p + side * (hw + 0.4) * n
            h = hf.height_at(np.array([road_pt[0], walk_pt[0]]), np.array([road_pt[1], walk_pt[1]]))
            steps.append(h[1] - h[0])
    steps = np.array(steps)
    # Curbs of 8-25 cm (lower at driveway ramps), up to 0.3 m where the road falls away.
    assert np.all((steps > 0.02) & (steps < 0.32)), steps
    # Not flat: over 40 m the ground rises or falls more than 0.2 m, yet gently (< 8 %).
    centre = np.array(
        [(town.bounds[0] + town.bounds[2]) / 2, (town.bounds[1] + town.bounds[3]) / 2]
    )
    xs, ys = np.meshgrid(np.linspace(-20, 20, 41) + centre[0], np.linspace(-20, 20, 41) + centre[1])
    window = town.terrain_shape.height(xs, ys)
    assert np.ptp(window) > 0.2
    grid = np.stack(
        np.meshgrid(
            np.linspace(town.bounds[0], town.bounds[2], 60),
            np.linspace(town.bounds[1], town.bounds[3], 60),
        ),
        -1,
    ).reshape(-1, 2)
    assert (
        np.max(np.linalg.norm(town.terrain_shape.gradient_at(grid[:, 0], grid[:, 1]), axis=1))
        < 0.08
    )


def test_boxes_sit_on_terrain(minute):
    hf = minute["world"].town.heightfield
    for states in minute["states"][::50]:
        b = states.boxes
        ground = hf.height_at(b.center[:, 0], b.center[:, 1])
        assert np.all(np.abs(b.center[:, 2] - 0.5 * b.size[:, 2] - ground) < 0.03)


def test_vehicles_follow_lanes_with_bounded_speeds(minute):
    town = minute["world"].town
    centreline = town.centreline_points(0.25)
    for states in minute["states"][::5]:
        b = states.boxes
        lane_agent = ~np.isnan(states.lane_offset) & ~states.merging & ~states.parking
        vehicles = lane_agent & (b.class_id == ObjectClass.VEHICLE)
        cyclists = lane_agent & (b.class_id == ObjectClass.CYCLIST)
        d = np.min(
            np.linalg.norm(states.lane_point_xy[lane_agent][:, None] - centreline[None], axis=-1),
            axis=1,
        )
        d_by_agent = np.full(len(b.kind), np.nan)
        d_by_agent[lane_agent] = d
        assert np.all(d_by_agent[vehicles] < 1.0), d_by_agent[vehicles].max()
        assert np.all(d_by_agent[cyclists] < 1.6)
        centre_d = np.min(
            np.linalg.norm(b.center[vehicles][:, None, :2] - centreline[None], axis=-1), axis=1
        )
        assert np.all(centre_d < 1.5)
        not_ped = b.class_id != ObjectClass.PEDESTRIAN
        assert np.all((states.speed[not_ped] >= 0) & (states.speed[not_ped] <= 15.0))
        ped = b.class_id == ObjectClass.PEDESTRIAN
        assert np.all(states.speed[ped] <= 1.8 + 1e-6)
        walkers = ped & ~states.standing
        assert np.all(
            (states.desired_speed[walkers] >= 0.5) & (states.desired_speed[walkers] <= 1.8)
        )
        assert np.all(states.speed[ped & states.standing] == 0.0)
    assert (
        max(s.speed[s.boxes.class_id == ObjectClass.VEHICLE].max() for s in minute["states"]) > 8.0
    )


def test_vehicles_stop_and_go_and_pedestrians_cross(minute):
    stopped_at = {}
    restarted = set()
    for k, states in enumerate(minute["states"]):
        moving_kind = ~states.parked & (states.boxes.class_id != ObjectClass.PEDESTRIAN)
        for tid, speed in zip(states.boxes.track_id[moving_kind], states.speed[moving_kind]):
            if speed < 0.01:
                stopped_at.setdefault(int(tid), k)
            elif speed > 1.0 and int(tid) in stopped_at:
                restarted.add(int(tid))
    assert len(restarted) >= 5
    still = [s for s in minute["states"][-1].speed[~minute["states"][-1].parked] if s < 0.01]
    assert len(still) >= 1  # there are stopped (not parked) vehicles at the end too
    assert np.any(minute["ped_states"] == PED_CROSSING)
    assert np.any(minute["ped_states"] == PED_STANDING)


def test_ego_pose_follows_terrain(minute):
    world = minute["world"]
    hf = world.town.heightfield
    speeds = minute["ego_speeds"]
    assert np.all((speeds >= 0) & (speeds <= 15.0))
    assert speeds.max() > 5.0
    moved = np.nonzero(speeds > 2.0)[0]
    assert len(moved) and np.any(speeds[moved[0] :] < 0.01), "the ego never stopped after driving"
    pitches = []
    for pose in minute["poses"][::10]:
        check_rigid(pose)
        x, y, z = pose[:3, 3]
        assert abs(z - hf.height_at(np.array([x]), np.array([y]))[0]) < 0.03
        forward = pose[:3, 0]
        flat = forward[:2] / np.linalg.norm(forward[:2])
        ahead = np.array([x, y]) + 3.0 * flat
        slope = (hf.height_at(np.array([ahead[0]]), np.array([ahead[1]]))[0] - z) / 3.0
        assert forward[2] == pytest.approx(slope, abs=0.02)
        pitches.append(forward[2])
    assert np.ptp(pitches) > 0.005  # it drives up and down, not on a flat plane


def test_no_collisions(minute):
    worst = 0.0
    for states, (ego_c, ego_lw, ego_yaw) in zip(minute["states"], minute["ego_boxes"]):
        b = states.boxes
        centers = np.vstack([b.center[:, :2], ego_c[None]])
        sizes = np.vstack([b.size[:, :2], ego_lw[None]])
        yaws = np.append(b.heading, ego_yaw)
        radius = 0.5 * np.linalg.norm(sizes, axis=1)
        i, j = np.triu_indices(len(centers), 1)
        close = np.linalg.norm(centers[i] - centers[j], axis=1) < radius[i] + radius[j]
        i, j = i[close], j[close]
        if len(i) == 0:
            continue
        corners = _box_corners(centers, sizes, yaws)
        depth = _pair_penetration(corners[i], corners[j])
        worst = max(worst, float(depth.max()))
    assert worst < 0.05, worst


def test_parked_vehicles_pull_out():
    config = WorldConfig(**{**SMALL, "pull_out_rate_per_s": 1.0})
    world = World(config, seed=4)
    parked_ids = set(world.actor_states().boxes.track_id[world.actor_states().parked].tolist())
    total = len(world.actor_states().boxes.kind)
    for _ in range(300):
        world.step(DT)
    states = world.actor_states()
    assert len(states.boxes.kind) == total
    moving_now = states.boxes.track_id[~states.parked & (states.speed > 1.0)]
    assert parked_ids & set(moving_now.tolist())
    assert states.parked.sum() < config.num_parked_vehicles


def test_step_and_scene_are_fast():
    world = World(WorldConfig(warmup_s=0.0), seed=2)
    world.step(DT)
    world.scene()
    blocks = []
    for _ in range(3):  # best of three blocks, so a busy machine does not fail the test
        start = time.perf_counter()
        for _ in range(40):
            world.step(DT)
            world.scene()
        blocks.append((time.perf_counter() - start) / 40)
    assert min(blocks) < 0.02, blocks
