"""Baselines that move the other road users as well as the ego, at constant velocity.

The kinds of :data:`dynocc.baselines.OBJECT_BASELINES`, in the shape of the other
baselines (:mod:`dynocc.baselines`) but with the forecast's backward flow beside the masses:

* :func:`constant_velocity_objects`: no labels; the objects are the dynamic masks' connected
  components, tracked over the observed frames
  (:func:`dynocc.object_tracks.object_tracks_from_masks`), what a tracker with
  constant-velocity extrapolation does;
* :func:`constant_velocity_objects_registered`: the same tracks, each with the velocity
  that registers its cells of the last observed frame on its dynamic occupied mass of the
  earlier ones (:func:`dynocc.motion_prior.registered_velocity`) instead of its centroid
  velocity: the registration of the explicit-motion family's velocity prior, used as a
  rule on the masks as given;
* :func:`constant_velocity_objects_labelled`: the labelled objects of the last observed frame
  with their ground-truth velocity (:func:`dynocc.object_tracks.object_tracks_from_labels`):
  perfect perception, no future information.

Each moving object's cells of the last observed frame move at its velocity into every future
frame and the cells it leaves become free (:func:`move_objects`); everything else is
``constant_velocity_last_frame_border_vacated``, which they all equal bit for bit when no object
moves.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import torch

from dynocc.baselines import (
    _check_window,
    _is_torch,
    _numpy,
    check_vacated_masses,
    constant_velocity_poses,
    ego_compensated_last_frame,
)
from dynocc.grids import DYNAMIC_OTHER_MPS, GridSpec
from dynocc.grids.warp import relative_se2, warp_masses
from dynocc.metrics.occupancy import FRAME_PERIOD_S
from dynocc.motion_prior import registered_velocity
from dynocc.object_tracks import (
    ASSOCIATION_GATE_M,
    ObjectTrack,
    object_tracks_from_labels,
    object_tracks_from_masks,
)

#: The velocities :func:`constant_velocity_objects` can give its tracks.
TRACK_VELOCITIES = ("centroid", "registered")


def move_objects(
    masses,
    poses,
    tracks: list[ObjectTrack],
    observed: int = 5,
    resolution_m: float = 1.0 / 3.0,
    ego_mask: np.ndarray | None = None,
    vacated: tuple[float, float] | None = None,
    free_masses: tuple[float, float] = (0.0, 0.95),
    min_speed_mps: float = DYNAMIC_OTHER_MPS,
    method: str = "bilinear",
    outside: str = "border",
    frame_period_s: float = FRAME_PERIOD_S,
) -> tuple[np.ndarray, np.ndarray]:
    """One window's forecast with the ego and the other road users at constant velocity.

    In the vehicle frame of the last observed frame ``k - 1``, future frame ``k - 1 + n``'s
    source is the last observed grid with the cells of every track at least as fast as
    ``min_speed_mps`` set to ``free_masses`` (what a moving object leaves becomes free),
    then each such track's masses pasted at its cells shifted by ``velocity * n *
    frame_period_s``, rounded to whole cells (the cell holding each shifted cell centre;
    cells leaving the grid are dropped; a later track wins a cell two reach). These sources
    go through :func:`dynocc.baselines.ego_compensated_last_frame` with the poses of
    :func:`dynocc.baselines.constant_velocity_poses`
    (ego footprint, ``vacated`` masses, ``outside`` fill as there), so with no moving track
    the result is :func:`dynocc.baselines.constant_velocity_last_frame` bit for bit.

    Args:
        masses: ``(T, 2, H, W)`` masses (m_O, m_F) of one window.
        poses: ``(T, 4, 4)`` world-from-vehicle poses (metres); only the observed are read.
        tracks: the objects of frame ``k - 1`` (:mod:`dynocc.object_tracks`).
        observed: number of observed frames ``k``.
        resolution_m, ego_mask, vacated, method, outside: as in
            :func:`dynocc.baselines.ego_compensated_last_frame`.
        free_masses: ``(m_O, m_F)`` of the cells a moving object leaves.
        min_speed_mps: slower tracks stay where they are.
        frame_period_s: time between frames, seconds.

    Returns ``(masses (S, 2, H, W), flow (S, 2, H, W) float32)``, ``S = T - k``: the
    forecast in each future frame's own vehicle frame, and its backward flow there (dx, dy),
    metres per frame in that frame's vehicle axes, ``-R velocity * frame_period_s`` (``R``
    the rotation from frame ``k - 1``'s axes into the future frame's) on the cells of a
    moved object (nearest cell), 0 elsewhere and on the ego footprint.
    """
    masses = np.asarray(masses)
    _check_window(masses, observed)
    if masses.ndim != 4:
        raise ValueError(f"masses must be one window (T, 2, H, W), got {masses.shape}")
    free_m_o, free_m_f = check_vacated_masses(free_masses)
    length, _, size, _ = masses.shape
    spec = GridSpec(size=size, resolution_m=float(resolution_m))
    future_poses = constant_velocity_poses(poses, observed)
    last = masses[observed - 1]
    steps = length - observed
    moving = [
        t for t in tracks if np.isfinite(t.velocity_mps).all() and t.speed_mps >= min_speed_mps
    ]
    dtype = last.dtype if np.issubdtype(last.dtype, np.floating) else np.dtype(np.float64)
    background = last.astype(dtype, copy=True)
    for track in moving:
        background[0, track.cells], background[1, track.cells] = free_m_o, free_m_f
    sources = np.repeat(background[None], steps, axis=0)
    step_flow = np.zeros((steps, 2, size, size), dtype=np.float64)  # frame k - 1 axes
    xs, ys = spec.cell_centers()
    for track in moving:
        rows, cols = np.nonzero(track.cells)
        velocity = np.asarray(track.velocity_mps, dtype=np.float64)
        for n in range(1, steps + 1):
            dx, dy = velocity * n * frame_period_s
            to_rows, to_cols = spec.cell_of(xs[rows, cols] + dx, ys[rows, cols] + dy)
            keep = (to_rows >= 0) & (to_rows < size) & (to_cols >= 0) & (to_cols < size)
            to_rows, to_cols = to_rows[keep], to_cols[keep]
            sources[n - 1][:, to_rows, to_cols] = last[:, rows[keep], cols[keep]]
            step_flow[n - 1][:, to_rows, to_cols] = -velocity[:, None] * frame_period_s
    forecast = ego_compensated_last_frame(
        masses,
        future_poses,
        observed,
        resolution_m,
        method,
        ego_mask,
        outside,
        vacated,
        sources=None if not moving else sources,
    )
    flow = np.zeros((steps, 2, size, size), dtype=np.float32)
    if moving:
        for n in range(steps):
            transform = relative_se2(future_poses[observed - 1], future_poses[observed + n])
            flow[n] = _flow_into_frame(step_flow[n], transform, spec)
        if ego_mask is not None:
            flow[:, :, np.asarray(ego_mask, dtype=bool)] = 0.0
    return forecast, flow


def _flow_into_frame(flow: np.ndarray, transform: np.ndarray, spec: GridSpec) -> np.ndarray:
    """``(2, H, W)`` vectors of one frame moved into another by ``transform`` (3, 3), the
    SE(2) from the first frame's vehicle points to the second's: every cell takes the
    vector of the first frame's cell holding its centre (nearest), rotated into the second
    frame's axes; 0 where that cell is off the grid."""
    xs, ys = spec.cell_centers()
    rotation, shift = transform[:2, :2], transform[:2, 2]
    source_x = rotation[0, 0] * (xs - shift[0]) + rotation[1, 0] * (ys - shift[1])
    source_y = rotation[0, 1] * (xs - shift[0]) + rotation[1, 1] * (ys - shift[1])
    rows, cols = spec.cell_of(source_x, source_y)
    inside = (rows >= 0) & (rows < spec.size) & (cols >= 0) & (cols < spec.size)
    looked_up = np.zeros_like(flow)
    looked_up[:, inside] = flow[:, rows[inside], cols[inside]]
    return np.einsum("ab,bhw->ahw", rotation, looked_up)


def _over_windows(single, masses, per_window: tuple, **options):
    """``single(masses, *per_window, **options)`` for one window ``(T, 2, H, W)`` or each
    window of a batch ``(B, T, 2, H, W)`` (the ``per_window`` arrays then batched too); numpy
    in, numpy out, torch in, torch out (masses in the input's dtype, flow float32)."""
    if _is_torch(masses):
        array = masses.detach().cpu()
        if not array.is_floating_point() or array.element_size() < 4:
            array = array.float()
        forecast, flow = _over_windows(
            single, array.numpy(), tuple(_numpy(a) for a in per_window), **options
        )
        return (
            torch.from_numpy(forecast).to(device=masses.device, dtype=masses.dtype),
            torch.from_numpy(flow).to(device=masses.device),
        )
    masses = np.asarray(masses)
    if masses.ndim == 5:
        results = [
            single(m, *(np.asarray(a)[b] for a in per_window), **options)
            for b, m in enumerate(masses)
        ]
        return np.stack([r[0] for r in results]), np.stack([r[1] for r in results])
    return single(masses, *(np.asarray(a) for a in per_window), **options)


def registered_tracks(
    tracks: list[ObjectTrack],
    masses: np.ndarray,
    poses: np.ndarray,
    dynamic_masks: np.ndarray,
    spec: GridSpec,
    frame_period_s: float = FRAME_PERIOD_S,
) -> list[ObjectTrack]:
    """``tracks`` with each one's velocity replaced by its registered velocity.

    The observed frames' dynamic occupied mass ``masses[t, 0] * dynamic_masks[t]`` is
    warped into the last frame's vehicle frame (bilinear, vacuous outside) and every
    track's cells are registered on it (:func:`dynocc.motion_prior.registered_velocity`:
    the lattice velocity whose straight path back lands on the most of that mass, summed
    over the track's cells), then turned from cells per frame into m/s over ground.

    Args:
        tracks: objects of the last observed frame (their ``cells``, frame ``k - 1``),
            disjoint and non-empty (as :func:`dynocc.object_tracks.object_tracks_from_masks`
            returns them; anything else is a ``ValueError``).
        masses: ``(k, 2, H, W)`` masses of the observed frames, each in its own frame (a
            NaN ``m_O`` counts as no mass).
        poses: ``(k, 4, 4)`` world-from-vehicle poses of those frames (metres).
        dynamic_masks: ``(k, H, W)`` bool dynamic cells of those frames.
        spec: the grids' geometry.
        frame_period_s: time between frames, seconds.
    """
    if not tracks:
        return []
    frames = masses.shape[0]
    occupied = np.empty((frames,) + spec.shape, dtype=np.float32)
    for t in range(frames):
        # a NaN mass would turn every score it touches NaN (and argmax then picks the first
        # candidate, the fastest): unknown mass registers nothing
        occupied_mass = np.nan_to_num(np.asarray(masses[t, 0], np.float64), nan=0.0)
        dynamic = (occupied_mass * dynamic_masks[t])[None]
        transform = relative_se2(poses[t], poses[frames - 1])
        occupied[t] = warp_masses(dynamic, transform, spec)[0]
    objects = np.zeros(spec.shape, dtype=np.int64)
    for number, track in enumerate(tracks, start=1):
        cells = np.asarray(track.cells, dtype=bool)
        if not cells.any() or (objects[cells] > 0).any():
            raise ValueError(
                f"track {number - 1} has no cells or shares cells with an earlier track: "
                "registered_tracks needs disjoint, non-empty tracks"
            )
        objects[cells] = number
    velocity = registered_velocity(torch.from_numpy(occupied), torch.from_numpy(objects))
    to_mps = spec.resolution_m / float(frame_period_s)
    out = []
    for track in tracks:
        row, col = (index[0] for index in np.nonzero(track.cells))
        track_velocity = velocity[:, row, col].double().numpy() * to_mps
        out.append(dataclasses.replace(track, velocity_mps=track_velocity))
    return out


def constant_velocity_objects(
    masses,
    poses,
    dynamic_masks,
    observed: int = 5,
    resolution_m: float = 1.0 / 3.0,
    ego_mask: np.ndarray | None = None,
    vacated: tuple[float, float] | None = None,
    free_masses: tuple[float, float] = (0.0, 0.95),
    gate_m: float = ASSOCIATION_GATE_M,
    min_speed_mps: float = DYNAMIC_OTHER_MPS,
    method: str = "bilinear",
    velocity: str = "centroid",
):
    """The ego and the objects of the dynamic masks at constant velocity, without labels.

    The observed frames' dynamic cells (off the ego footprint) are tracked as objects
    (:func:`dynocc.object_tracks.object_tracks_from_masks`: connected components, world
    centroids associated within ``gate_m``, velocity over ground) and moved by
    :func:`move_objects`; with no moving object this is
    :func:`dynocc.baselines.constant_velocity_last_frame` with ``outside="border"``.

    Args:
        masses: ``(T, 2, H, W)`` or ``(B, T, 2, H, W)`` masses (m_O, m_F).
        poses: ``(T, 4, 4)`` or ``(B, T, 4, 4)`` world-from-vehicle poses (metres).
        dynamic_masks: ``(T, H, W)`` or ``(B, T, H, W)`` bool dynamic cells (e.g. a
            segmenter's predicted masks); only the observed frames are read.
        velocity: each track's velocity, ``"centroid"`` (the tracker's) or
            ``"registered"`` (:func:`registered_tracks`).
        Others: as in :func:`move_objects` and
            :func:`dynocc.object_tracks.object_tracks_from_masks`.

    Returns ``(masses, flow)``, ``(..., T - observed, 2, H, W)`` each, as
    :func:`move_objects`.
    """

    if velocity not in TRACK_VELOCITIES:
        raise ValueError(f"velocity must be one of {TRACK_VELOCITIES}, got {velocity!r}")

    def single(window, window_poses, window_masks, **options):
        spec = GridSpec(size=window.shape[-1], resolution_m=float(resolution_m))
        seen = np.asarray(window_masks[:observed], dtype=bool)
        if ego_mask is not None:
            seen = seen & ~np.asarray(ego_mask, dtype=bool)
        seen_poses = np.asarray(window_poses, dtype=np.float64)[:observed]
        tracks = object_tracks_from_masks(seen, seen_poses, spec, gate_m)
        if velocity == "registered":
            tracks = registered_tracks(
                tracks, np.asarray(window)[:observed], seen_poses, seen, spec
            )
        return move_objects(window, window_poses, tracks, **options)

    return _over_windows(
        single,
        masses,
        (poses, dynamic_masks),
        observed=observed,
        resolution_m=resolution_m,
        ego_mask=ego_mask,
        vacated=vacated,
        free_masses=free_masses,
        min_speed_mps=min_speed_mps,
        method=method,
    )


def constant_velocity_objects_registered(masses, poses, dynamic_masks, **options):
    """:func:`constant_velocity_objects` with each track's registered velocity
    (:func:`registered_tracks`) in place of its centroid velocity; ``options`` as there."""
    return constant_velocity_objects(masses, poses, dynamic_masks, velocity="registered", **options)


def constant_velocity_objects_labelled(
    masses,
    poses,
    object_id,
    flow,
    observed: int = 5,
    resolution_m: float = 1.0 / 3.0,
    ego_mask: np.ndarray | None = None,
    vacated: tuple[float, float] | None = None,
    free_masses: tuple[float, float] = (0.0, 0.95),
    min_speed_mps: float = DYNAMIC_OTHER_MPS,
    method: str = "bilinear",
):
    """:func:`constant_velocity_objects` with perfect perception and no future information:
    the labelled objects of the last observed frame ``k - 1`` (its occupied cells, m_O >
    m_F, of each ``object_id``, off the ego footprint) with the velocity of their
    ground-truth backward flow there
    (:func:`dynocc.object_tracks.object_tracks_from_labels`).

    Args:
        object_id: ``(T, H, W)`` or ``(B, T, H, W)`` integer object of every cell, -1 none.
        flow: ``(T, 2, H, W)`` or ``(B, T, 2, H, W)`` backward flow (dx, dy), metres, in
            each frame's vehicle axes, NaN where unknown. Only frame ``k - 1`` of both is
            read.
        Others: as in :func:`constant_velocity_objects`.
    """

    def single(window, window_poses, window_ids, window_flow, **options):
        last = np.asarray(window[observed - 1], dtype=np.float64)
        occupied = last[0] > last[1]
        if ego_mask is not None:
            occupied &= ~np.asarray(ego_mask, dtype=bool)
        tracks = object_tracks_from_labels(
            window_ids[observed - 1], window_flow[observed - 1], occupied
        )
        return move_objects(window, window_poses, tracks, **options)

    return _over_windows(
        single,
        masses,
        (poses, object_id, flow),
        observed=observed,
        resolution_m=resolution_m,
        ego_mask=ego_mask,
        vacated=vacated,
        free_masses=free_masses,
        min_speed_mps=min_speed_mps,
        method=method,
    )


__all__ = [
    "TRACK_VELOCITIES",
    "constant_velocity_objects",
    "constant_velocity_objects_labelled",
    "constant_velocity_objects_registered",
    "registered_tracks",
    "move_objects",
]
