"""Simulated segments as frame records: World (town, traffic, ego) + ray-casting LiDAR.

Each segment is an independent world (its own town and traffic) drawn from
``SeedSequence([seed, segment_index])``, warmed up so traffic flows, then swept at the
LiDAR rate. Labels the simulator knows exactly are attached per point: ``ground`` (terrain
returns, road, curbs and sidewalks included), ``surface`` (the
:class:`~dynocc.data.frame.Surface` under each ground return: road, sidewalk and curb,
terrain; ``NONE`` elsewhere), ``track_id`` (the actor hit, -1 otherwise)
and ``moving`` (the actor's speed over ground exceeds its class threshold).
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

from dynocc.data.frame import Boxes, Frame, ObjectClass, Segment
from dynocc.data.sim.lidar import LidarConfig, cast_sweep
from dynocc.data.sim.scene import TERRAIN_HIT, Scene
from dynocc.data.sim.world import EGO_FOOTPRINT_X_M, EGO_FOOTPRINT_Y_M, World

EGO_HEIGHT_M = 2.0


def segment_name(seed: int, index: int) -> str:
    return f"sim_s{seed}_{index:03d}"


def segment_seeds(seed: int, index: int) -> tuple[int, int]:
    """(world seed, sensor seed) of segment ``index``: independent streams of one root seed."""
    world_seq, sensor_seq = np.random.SeedSequence([seed, index]).spawn(2)
    return int(world_seq.generate_state(1)[0]), int(sensor_seq.generate_state(1)[0])


def simulate_segment(sim_cfg, seed: int, index: int) -> Segment:
    """Segment ``index`` of the simulated dataset drawn from ``seed``; frames made on demand.

    Args:
        sim_cfg: a ``SimConfig`` (``world``, ``lidar``, lengths and moving thresholds).
    """
    lidar: LidarConfig = sim_cfg.lidar
    frame_period_us = int(round(1e6 / lidar.rate_hz))

    def frames() -> Iterator[Frame]:
        world_seed, sensor_seed = segment_seeds(seed, index)
        world = World(sim_cfg.world, seed=world_seed)  # warms up traffic on construction
        rng = np.random.default_rng(sensor_seed)
        for k in range(sim_cfg.frames_per_segment):
            if k:
                world.step(1.0 / lidar.rate_hz)
            yield sweep_frame(world, lidar, rng, k * frame_period_us, sim_cfg)

    return Segment(
        name=segment_name(seed, index),
        source="sim",
        num_frames=sim_cfg.frames_per_segment,
        frames=frames,
    )


def object_is_moving(class_id: np.ndarray, speed_mps: np.ndarray, sim_cfg) -> np.ndarray:
    """Moving flag by class threshold (vehicles vs everything else), elementwise."""
    threshold = np.where(
        class_id == ObjectClass.VEHICLE,
        sim_cfg.moving_speed_vehicle_mps,
        sim_cfg.moving_speed_other_mps,
    )
    return speed_mps > threshold


def sweep_frame(
    world: World, lidar: LidarConfig, rng: np.random.Generator, timestamp_us: int, sim_cfg
) -> Frame:
    """One frame record of the world's current instant, in the ego's vehicle frame."""
    scene: Scene = world.scene()
    pose = world.ego_pose()
    sweep = cast_sweep(scene, pose, lidar, rng)
    points = sweep.points_vehicle
    object_index = sweep.object_index

    # Real datasets drop returns on the ego vehicle; the simulator must never produce them.
    inside_ego = (
        (points[:, 0] > EGO_FOOTPRINT_X_M[0])
        & (points[:, 0] < EGO_FOOTPRINT_X_M[1])
        & (points[:, 1] > EGO_FOOTPRINT_Y_M[0])
        & (points[:, 1] < EGO_FOOTPRINT_Y_M[1])
        & (points[:, 2] < EGO_HEIGHT_M)
    )
    points = points[~inside_ego]
    object_index = object_index[~inside_ego]

    table_class = np.array([o.class_id for o in scene.objects] or [0], np.int64)
    table_track = np.array([o.track_id for o in scene.objects] or [-1], np.int64)
    table_speed = np.array([np.linalg.norm(o.velocity[:2]) for o in scene.objects] or [0.0])
    table_moving = object_is_moving(table_class, table_speed, sim_cfg)

    # Surface of each ground return, looked up where it landed (world frame).
    on_ground = object_index == TERRAIN_HIT
    surface = np.zeros(points.shape[0], np.int8)
    if on_ground.any():
        world_xy = points[on_ground].astype(np.float64) @ pose[:2, :3].T + pose[:2, 3]
        surface[on_ground] = scene.terrain.surface_at(world_xy[:, 0], world_xy[:, 1])

    hit_object = object_index >= 0
    safe_index = np.where(hit_object, object_index, 0)
    track_id = np.where(hit_object, table_track[safe_index], -1)
    moving = hit_object & table_moving[safe_index]

    return Frame(
        timestamp_us=int(timestamp_us),
        points=points.astype(np.float32, copy=False),
        pose=pose,
        sensor_origin=np.asarray(lidar.mount_xyz_m, np.float64),
        boxes=boxes_in_vehicle_frame(scene, pose, lidar.max_range_m),
        ground=on_ground,
        track_id=track_id.astype(np.int64),
        moving=moving,
        surface=surface,
    )


def boxes_in_vehicle_frame(scene: Scene, pose: np.ndarray, max_range_m: float) -> Boxes:
    """Labelled actors within ``max_range_m`` of the ego, as boxes in its vehicle frame."""
    labelled = [o for o in scene.objects if o.labelled]
    if not labelled:
        return Boxes.empty()
    rotation_t = pose[:3, :3].T
    centers = np.array([o.center for o in labelled], np.float64)
    centers_v = (centers - pose[:3, 3]) @ rotation_t.T
    near = np.linalg.norm(centers_v[:, :2], axis=1) <= max_range_m
    headings = np.array([o.heading for o in labelled])
    heading_dirs = np.stack([np.cos(headings), np.sin(headings), np.zeros_like(headings)], axis=1)
    heading_dirs_v = heading_dirs @ rotation_t.T
    velocities_v = np.array([o.velocity for o in labelled], np.float64) @ rotation_t.T
    return Boxes(
        center=centers_v[near],
        size=np.array([o.size for o in labelled], np.float64)[near],
        heading=np.arctan2(heading_dirs_v[:, 1], heading_dirs_v[:, 0])[near],
        class_id=np.array([o.class_id for o in labelled], np.int8)[near],
        track_id=np.array([o.track_id for o in labelled], np.int64)[near],
        velocity=velocities_v[near],
    )
