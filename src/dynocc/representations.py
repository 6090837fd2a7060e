"""Frames of one segment -> the occupancy representations every model consumes.

Per frame: drop non-finite returns, remove the ground, drop returns above the height limit,
ray-trace the sensor grid map (SGM; which returns free space is ``free_space``, see
:func:`dynocc.grids.raytrace.sensor_grid_map_from_returns`), mark the ground-truth
dynamic cells and, for sources with labelled boxes, the ground-truth motion (backward flow
and object ids, :mod:`dynocc.grids.motion`). Per segment:
residual grid maps (RGM) for every configured offset and the evidential OGMs (recursive
Dempster-Shafer filter from the segment's first frame, with ego-motion compensation).
All grids follow the convention of :mod:`dynocc.grids`.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np

from dynocc import world_statistics
from dynocc.data.frame import Frame, Segment
from dynocc.errors import FrameError
from dynocc.grids import FREE_SPACE_OPTIONS, Cell, GridSpec
from dynocc.grids.evidential import evidential_ogms
from dynocc.grids.ground import finite_rows, height_filter, remove_ground
from dynocc.grids.ground.scoring import surface_confusion
from dynocc.grids.labels import dynamic_cell_mask, frame_point_is_dynamic
from dynocc.grids.motion import DEFAULT_FRAME_PERIOD_S, frame_motion_labels, no_motion_labels
from dynocc.grids.raytrace import ego_footprint_mask, sensor_grid_map_from_returns
from dynocc.grids.rgm import residual_grid_maps
from dynocc.store.grids import SegmentGrids, masses_to_float16

log = logging.getLogger(__name__)

STEPS = ("ground", "sgm", "dynamic", "motion", "rgm", "eogm")


@dataclass
class RepresentationParams:
    """What the preprocessing needs to know (a plain mirror of the config sections)."""

    spec: GridSpec
    max_point_height_m: float
    ego_x_m: tuple[float, float]
    ego_y_m: tuple[float, float]
    ground_method: str
    free_space: str
    rgm_offsets: list[int]
    rgm_tolerance_cells: int
    alpha: float
    occupied_mass: float
    free_mass: float
    dynamic_source: str
    dynamic_vehicle_mps: float
    dynamic_other_mps: float
    box_enlarge_m: float

    @staticmethod
    def from_dict(values: dict) -> RepresentationParams:
        """The inverse of ``dataclasses.asdict`` (as a manifest or a checkpoint records it)."""
        values = dict(values)
        spec = values.pop("spec")
        values["spec"] = spec if isinstance(spec, GridSpec) else GridSpec(**spec)
        values["ego_x_m"] = tuple(values["ego_x_m"])
        values["ego_y_m"] = tuple(values["ego_y_m"])
        values["rgm_offsets"] = [int(k) for k in values["rgm_offsets"]]
        return RepresentationParams(**values)


@dataclass
class SegmentStats:
    """Counts and timings of one processed segment (summed over frames)."""

    frames: int = 0
    points: int = 0
    dropped_nonfinite: int = 0
    ground_tp: int = 0
    ground_fp: int = 0
    ground_fn: int = 0
    cells: dict = field(default_factory=lambda: {c.name.lower(): 0 for c in Cell})
    dynamic_cells: int = 0
    seconds: dict = field(default_factory=lambda: {s: 0.0 for s in STEPS})
    # (len(Surface), 3) true positives, false positives, false negatives by surface
    # (dynocc.grids.ground.scoring.surface_confusion); None without surface labels
    ground_by_surface: list | None = None
    world: dict = field(default_factory=world_statistics.empty_counts)


def _frames_with_neighbours(
    segment: Segment,
) -> Iterator[tuple[int, Frame | None, Frame, Frame | None]]:
    """(index, previous, current, next) over a segment, streaming (three frames in memory)."""
    iterator = iter(segment)
    previous, current = None, next(iterator, None)
    index = 0
    while current is not None:
        following = next(iterator, None)
        yield index, previous, current, following
        previous, current, index = current, following, index + 1


def _check_frame(frame: Frame, segment_name: str, index: int, last_timestamp: int | None) -> None:
    where = f"segment {segment_name}, frame {index}: "
    if frame.pose is None:
        raise FrameError(f"{where}pose is missing")
    frame.validate(where=where)
    if last_timestamp is not None and frame.timestamp_us <= last_timestamp:
        raise FrameError(
            f"{where}timestamp {frame.timestamp_us} us does not follow the previous frame's {last_timestamp} us"
        )


def _drop_nonfinite(frame: Frame) -> tuple[Frame, int]:
    finite = finite_rows(frame.points)
    dropped = int(frame.num_points - finite.sum())
    if not dropped:
        return frame, 0
    per_point = {
        name: getattr(frame, name)[finite]
        for name in ("intensity", "ground", "track_id", "moving", "surface")
        if getattr(frame, name) is not None
    }
    return (
        Frame(
            frame.timestamp_us,
            frame.points[finite],
            frame.pose,
            frame.sensor_origin,
            frame.boxes,
            **per_point,
        ),
        dropped,
    )


def split_returns(points: np.ndarray, params: RepresentationParams):
    """``(is_ground, is_obstacle)`` (N,) bool of finite ``(N, 3)`` vehicle-frame returns:
    ground returns, and the non-ground returns under the height limit (the ones that
    occupy cells)."""
    is_ground = remove_ground(points, params.ground_method)
    return is_ground, ~is_ground & height_filter(points, params.max_point_height_m)


def frame_sgm(
    points: np.ndarray,
    is_ground: np.ndarray,
    is_obstacle: np.ndarray,
    sensor_origin: np.ndarray,
    params: RepresentationParams,
    ego_mask: np.ndarray,
) -> np.ndarray:
    """``(H, W)`` uint8 SGM of one sweep from :func:`split_returns`; ``sensor_origin`` ``(3,)``
    the LiDAR in the vehicle frame, metres. Shared by ``preprocess`` and
    :mod:`dynocc.runtime`."""
    return sensor_grid_map_from_returns(
        points,
        is_obstacle,
        is_ground,
        np.asarray(sensor_origin)[:2],
        params.spec,
        ego_mask,
        free_space=params.free_space,
    )


def representation_ego_mask(params: RepresentationParams) -> np.ndarray:
    """``(H, W)`` bool ego footprint of the grid of ``params``."""
    return ego_footprint_mask(params.spec, tuple(params.ego_x_m), tuple(params.ego_y_m))


def free_space_comparison(
    segment: Segment, params: RepresentationParams, frame_index: int
) -> tuple[dict[str, dict[str, float]], dict[str, np.ndarray]]:
    """The SGM of every ``preprocess.free_space`` option over one segment.

    Returns the cell-class fractions per option over all frames of ``segment`` and the
    ``(H, W)`` SGM of each option at ``frame_index`` (clipped to the segment), for the
    figure that compares them.
    """
    spec = params.spec
    ego_mask = ego_footprint_mask(spec, tuple(params.ego_x_m), tuple(params.ego_y_m))
    counts = {option: np.zeros(len(Cell), np.int64) for option in FREE_SPACE_OPTIONS}
    shown: dict[str, np.ndarray] = {}
    last = min(max(frame_index, 0), segment.num_frames - 1)
    for index, frame in enumerate(segment):
        frame, _ = _drop_nonfinite(frame)
        is_ground, keep = split_returns(frame.points, params)
        for option in FREE_SPACE_OPTIONS:
            sgm = sensor_grid_map_from_returns(
                frame.points,
                keep,
                is_ground,
                frame.sensor_origin[:2],
                spec,
                ego_mask,
                free_space=option,
            )
            counts[option] += np.bincount(sgm.ravel(), minlength=len(Cell))
            if index == last:
                shown[option] = sgm
    fractions = {
        option: {c.name.lower(): round(float(n[c] / max(n.sum(), 1)), 5) for c in Cell}
        for option, n in counts.items()
    }
    return fractions, shown


def segment_representations(
    segment: Segment, params: RepresentationParams, motion_labels: bool | None = None
) -> tuple[SegmentGrids, SegmentStats]:
    """Every grid of ``segment`` (see :class:`SegmentGrids`) and its statistics.

    ``motion_labels``: compute the ground-truth flow and object ids from the frames' boxes
    (enlarged by ``box_enlarge_m``, as the dynamic mask); False stores them as unknown
    (flow NaN, ids -1); None decides from the segment
    (:func:`dynocc.data.sources.has_motion_labels`).

    Raises:
        FrameError: a frame with the wrong point shape, a missing or non-rigid pose, or a
            timestamp that does not increase; the message names segment and frame.
    """
    if motion_labels is None:
        from dynocc.data.sources import has_motion_labels

        motion_labels = has_motion_labels(segment)
    spec = params.spec
    ego_mask = representation_ego_mask(params)
    half = spec.half_extent_m
    stats = SegmentStats()
    sgms, masks, poses, timestamps, flows, object_ids = [], [], [], [], [], []
    last_timestamp = None
    for index, previous, frame, following in _frames_with_neighbours(segment):
        _check_frame(frame, segment.name, index, last_timestamp)
        last_timestamp = frame.timestamp_us
        frame, dropped = _drop_nonfinite(frame)
        stats.dropped_nonfinite += dropped
        stats.frames += 1
        stats.points += frame.num_points
        points = frame.points

        started = time.perf_counter()
        is_ground, keep = split_returns(points, params)
        stats.seconds["ground"] += time.perf_counter() - started
        if frame.ground is not None:
            in_grid = (np.abs(points[:, 0]) < half) & (np.abs(points[:, 1]) < half)
            truth, guess = frame.ground[in_grid], is_ground[in_grid]
            stats.ground_tp += int((truth & guess).sum())
            stats.ground_fp += int((~truth & guess).sum())
            stats.ground_fn += int((truth & ~guess).sum())
        if frame.surface is not None:
            confusion = surface_confusion(points, is_ground, frame.surface, half)
            if stats.ground_by_surface is not None:
                confusion += np.asarray(stats.ground_by_surface)
            stats.ground_by_surface = confusion.tolist()

        started = time.perf_counter()
        sgm = frame_sgm(points, is_ground, keep, frame.sensor_origin, params, ego_mask)
        stats.seconds["sgm"] += time.perf_counter() - started

        started = time.perf_counter()
        point_dynamic = frame_point_is_dynamic(
            frame,
            previous,
            following,
            source=params.dynamic_source,
            vehicle_threshold_mps=params.dynamic_vehicle_mps,
            other_threshold_mps=params.dynamic_other_mps,
            enlarge_m=params.box_enlarge_m,
        )
        # Only the returns the SGM occupied with count (the same cells as points[keep]).
        mask = dynamic_cell_mask(points, point_dynamic & keep, sgm, spec)
        stats.seconds["dynamic"] += time.perf_counter() - started
        world_statistics.add_frame(stats.world, frame.num_points, sgm, mask, frame.boxes)

        if motion_labels:
            started = time.perf_counter()
            # The first frame's boxes fall back to their velocity over the next frame period.
            dt_s = None
            if previous is None:
                dt_s = (
                    (following.timestamp_us - frame.timestamp_us) * 1e-6
                    if following is not None
                    else DEFAULT_FRAME_PERIOD_S
                )
            flow, object_id = frame_motion_labels(
                frame, previous, spec, params.box_enlarge_m, dt_s=dt_s
            )
            flows.append(flow.astype(np.float16))
            object_ids.append(object_id)
            stats.seconds["motion"] += time.perf_counter() - started

        sgms.append(sgm)
        masks.append(mask)
        poses.append(frame.pose)
        timestamps.append(frame.timestamp_us)
    if not sgms:
        raise FrameError(f"segment {segment.name}: no frames")
    if stats.dropped_nonfinite:
        log.warning(
            "segment %s: dropped %d non-finite points", segment.name, stats.dropped_nonfinite
        )

    sgm_stack = np.stack(sgms)
    pose_stack = np.stack(poses).astype(np.float64)
    started = time.perf_counter()
    rgms, rgm_valid = residual_grid_maps(
        sgm_stack,
        pose_stack,
        list(params.rgm_offsets),
        spec,
        tolerance_cells=params.rgm_tolerance_cells,
    )
    stats.seconds["rgm"] += time.perf_counter() - started
    started = time.perf_counter()
    eogm = evidential_ogms(
        sgm_stack,
        pose_stack,
        spec,
        alpha=params.alpha,
        occupied_mass=params.occupied_mass,
        free_mass=params.free_mass,
    )
    stats.seconds["eogm"] += time.perf_counter() - started

    counts = np.bincount(sgm_stack.ravel(), minlength=len(Cell))
    stats.cells = {c.name.lower(): int(counts[c]) for c in Cell}
    mask_stack = np.stack(masks)
    stats.dynamic_cells = int(mask_stack.sum())
    if motion_labels:
        flow_stack, object_id_stack = np.stack(flows), np.stack(object_ids)
    else:
        flow_stack, object_id_stack = no_motion_labels(len(sgms), spec)
    grids = SegmentGrids(
        name=segment.name,
        timestamps_us=np.asarray(timestamps, np.int64),
        poses=pose_stack,
        sgm=sgm_stack,
        eogm=masses_to_float16(eogm, axis=1),
        dynamic_mask=mask_stack,
        rgm=rgms,
        rgm_offsets=np.asarray(params.rgm_offsets, np.int64),
        rgm_valid=rgm_valid,
        resolution_m=float(spec.resolution_m),
        flow=flow_stack,
        object_id=object_id_stack,
        motion_labels=bool(motion_labels),
    )
    return grids, stats
