"""Trivial occupancy prediction baselines, in the shape of the models' predictions.

Given a window of ``T`` eOGM masses of which the first ``observed`` are observed, every
baseline returns masses for the ``T - observed`` future frames ``observed .. T-1``:
``(T - observed, 2, H, W)`` for one window ``(T, 2, H, W)``, ``(B, T - observed, 2, H, W)``
for a batch ``(B, T, 2, H, W)`` (as ``PredictorModule.predict_future``). numpy in, numpy
out; torch in, torch out (same device and dtype).

* :func:`last_frame`: the last observed eOGM repeated, in its own vehicle frame (no
  ego-motion compensation): the "nothing changes, nothing moves" baseline.
* :func:`constant_velocity_last_frame`: the last observed eOGM moved into each future
  vehicle frame with poses extrapolated from the last two observed ones
  (:func:`constant_velocity_poses`): a static world and an ego at constant speed and yaw
  rate, with no future information.
* :func:`ego_compensated_last_frame`: the last observed eOGM moved into each future vehicle
  frame with the recorded future ego poses (known in evaluation; they stand for a planner's
  intended motion): the "static world" baseline.

Both moving baselines leave the cells the last grid does not reach (the ego drives into
them) vacuous by default; with ``outside="border"`` (the ``*_border`` kinds of
:data:`BASELINE_KINDS`) the last grid's border cells extend outward instead, the rule a
compensated predictor's output warp uses by default (``predictor.outside_fill``), so that
a table can tell what the network learned from what the fill gives. The ``*_border_vacated``
kinds also fill the cells the ego leaves (its last footprint, which the eOGM filter forgets)
with ``vacated`` masses, the training windows' mean there
(:meth:`dynocc.lit.predictor_data.SequenceDataset.vacated_footprint_masses`), instead of
leaving them vacuous: the constant a compensated predictor with ``predictor.footprint:
learned`` starts from, as a rule that learns nothing else.

The kinds of :data:`OBJECT_BASELINES` also move the other road users at constant velocity
(:mod:`dynocc.object_baselines`).
"""

from __future__ import annotations

import numpy as np

from dynocc.grids import GridSpec
from dynocc.grids.warp import relative_se2, warp_masses

# The trivial baselines every table compares against.
BASELINE_KINDS = (
    "last_frame",
    "constant_velocity_last_frame",
    "ego_compensated_last_frame",
    "constant_velocity_last_frame_border",
    "ego_compensated_last_frame_border",
    "constant_velocity_last_frame_border_vacated",
    "ego_compensated_last_frame_border_vacated",
    "constant_velocity_objects",
    "constant_velocity_objects_registered",
    "constant_velocity_objects_labelled",
)
#: The kinds that also move other road users (:mod:`dynocc.object_baselines`), and where
#: their objects come from: ``"predicted"``, the predicted dynamic masks
#: (``constant_velocity_objects``, ``constant_velocity_objects_registered``);
#: ``"labels"``, the labelled objects and their ground-truth flow
#: (``constant_velocity_objects_labelled``).
OBJECT_BASELINES = {
    "constant_velocity_objects": "predicted",
    "constant_velocity_objects_registered": "predicted",
    "constant_velocity_objects_labelled": "labels",
}
#: Suffix of the baseline kinds that extend the last grid's border (``outside="border"``).
BORDER_SUFFIX = "_border"
#: Suffix of the kinds that also fill the vacated ego footprint with estimated masses.
VACATED_SUFFIX = "_vacated"


def baseline_settings(kind: str) -> tuple[str, str, bool]:
    """``(motion, outside, vacated)`` of a baseline kind of :data:`BASELINE_KINDS`: the
    function name (``"last_frame"``, ``"constant_velocity_last_frame"``,
    ``"ego_compensated_last_frame"`` or, for every kind of :data:`OBJECT_BASELINES`,
    ``"constant_velocity_objects"``), the fill of unseen cells (``"vacuous"`` /
    ``"border"``) and whether the vacated footprint takes estimated masses."""
    if kind not in BASELINE_KINDS:
        raise ValueError(f"kind must be one of {BASELINE_KINDS}, got {kind!r}")
    if kind in OBJECT_BASELINES:
        return "constant_velocity_objects", "border", True
    vacated = kind.endswith(VACATED_SUFFIX)
    kind = kind.removesuffix(VACATED_SUFFIX)
    outside = "border" if kind.endswith(BORDER_SUFFIX) else "vacuous"
    return kind.removesuffix(BORDER_SUFFIX), outside, vacated


def check_vacated_masses(vacated) -> tuple[float, float]:
    """``(m_O, m_F)`` as floats; ValueError unless both are >= 0 and sum to at most 1 (to
    1e-5: estimates are rounded to 6 decimals)."""
    try:
        m_o, m_f = (float(v) for v in vacated)
    except (TypeError, ValueError):
        raise ValueError(f"vacated must be masses (m_O, m_F), got {vacated!r}") from None
    if not (m_o >= 0 and m_f >= 0 and m_o + m_f <= 1 + 1e-5):
        raise ValueError(f"vacated must be masses (m_O, m_F) >= 0 summing to <= 1, got {vacated}")
    return m_o, m_f


def _is_torch(x) -> bool:
    return type(x).__module__.startswith("torch")


def _check_window(masses, observed: int) -> None:
    if masses.ndim not in (4, 5) or masses.shape[-3] != 2:
        raise ValueError(
            f"masses must be (T, 2, H, W) or (B, T, 2, H, W), got {tuple(masses.shape)}"
        )
    length = masses.shape[-4]
    if not 1 <= observed < length:
        raise ValueError(
            f"observed must be in [1, {length - 1}] for {length} frames, got {observed}"
        )


def last_frame(masses, observed: int = 5):
    """The last observed eOGM ``masses[..., observed - 1, :, :, :]`` repeated for every
    future frame, without ego-motion compensation.

    Args:
        masses: ``(T, 2, H, W)`` or ``(B, T, 2, H, W)`` masses (m_O, m_F) of the window
            (frames ``>= observed`` are not read).
        observed: number of observed frames (paper: 5 of 20).

    Returns ``(..., T - observed, 2, H, W)``, a new array / tensor of the input's type.
    """
    _check_window(masses, observed)
    last = masses[..., observed - 1 : observed, :, :, :]
    future = masses.shape[-4] - observed
    if _is_torch(masses):
        return last.expand(*last.shape[:-4], future, *last.shape[-3:]).clone()
    return np.repeat(np.asarray(last), future, axis=-4)


def ego_compensated_last_frame(
    masses,
    poses,
    observed: int = 5,
    resolution_m: float = 1.0 / 3.0,
    method: str = "bilinear",
    ego_mask: np.ndarray | None = None,
    outside: str = "vacuous",
    vacated: tuple[float, float] | None = None,
    sources=None,
):
    """The last observed eOGM moved by the future ego motion into every future vehicle frame.

    Future frame ``t`` (``observed <= t < T``) gets ``warp_masses(masses[observed - 1],
    relative_se2(poses[observed - 1], poses[t]), spec, method)``: the grid of the last
    observed frame resampled in the vehicle frame of ``t`` (:mod:`dynocc.grids.warp`); the
    world is assumed static; cells with no source in the last grid are vacuous (p = 0.5)
    with ``outside="vacuous"`` (the default), or take its border cells with ``"border"``.

    Args:
        masses: ``(T, 2, H, W)`` or ``(B, T, 2, H, W)`` masses (m_O, m_F), square grids
            (``H = W``) in the convention of :mod:`dynocc.grids`.
        poses: ``(T, 4, 4)`` or ``(B, T, 4, 4)`` world-from-vehicle poses of the window's
            frames (metres), e.g. ``SegmentGrids.poses[start : start + T]``.
        observed: number of observed frames.
        resolution_m: grid resolution, metres per cell (``SegmentGrids.resolution_m``).
        method: ``"bilinear"`` (default) or ``"nearest"``, see
            :func:`dynocc.grids.warp.warp_masses`.
        ego_mask: optional ``(H, W)`` bool ego footprint
            (:func:`dynocc.grids.raytrace.ego_footprint_mask`). Given, the last frame's ego
            cells are made vacuous before the warp (where the ego was is no observation, as
            in the eOGM filter) and every future frame gets the last frame's masses on the
            footprint (the ego is always there). None (default): a plain warp, the ego's
            footprint moves with the rest.
        outside: cells with no source in the last grid: ``"vacuous"`` (default) or
            ``"border"`` (its border cells extended; :func:`dynocc.grids.warp.warp_masses`).
        vacated: ``(m_O, m_F)`` the last frame's ego cells take before the warp instead of
            vacuous ones (needs ``ego_mask``): what the cells the ego leaves become, e.g.
            the training windows' mean there. None (default): vacuous.
        sources: optional ``(..., T - observed, 2, H, W)`` masses in the vehicle frame of
            the last observed frame, one per future frame, warped instead of the last frame
            (e.g. with other road users moved, :mod:`dynocc.object_baselines`); the ego
            footprint's vacated masses and paste still come from the last frame's rule.
            None (default): the last observed frame for every future frame.

    Returns ``(..., T - observed, 2, H, W)`` of the input's type and floating dtype (torch:
    the warp runs on CPU numpy, the result goes back to the input's device).
    """
    _check_window(masses, observed)
    if _is_torch(masses):
        import torch

        array = masses.detach().cpu()
        dtype = masses.dtype
        if not array.is_floating_point() or array.element_size() < 4:
            array = array.float()
        out = ego_compensated_last_frame(
            array.numpy(),
            _numpy(poses),
            observed,
            resolution_m,
            method,
            ego_mask,
            outside,
            vacated,
            None if sources is None else _numpy(sources).astype(array.numpy().dtype),
        )
        return torch.from_numpy(out).to(device=masses.device, dtype=dtype)
    masses = np.asarray(masses)
    poses = np.asarray(_numpy(poses), np.float64)
    if masses.ndim == 5:
        if poses.shape[0] != masses.shape[0]:
            raise ValueError(f"poses {poses.shape} do not match a batch of {masses.shape[0]}")
        per_window = [None] * len(masses) if sources is None else np.asarray(sources)
        return np.stack(
            [
                ego_compensated_last_frame(
                    m, p, observed, resolution_m, method, ego_mask, outside, vacated, src
                )
                for m, p, src in zip(masses, poses, per_window)
            ]
        )
    length, _, height, width = masses.shape
    if height != width:
        raise ValueError(f"grids must be square, got {height} x {width}")
    if poses.shape != (length, 4, 4):
        raise ValueError(f"poses must be ({length}, 4, 4), got {poses.shape}")
    spec = GridSpec(size=height, resolution_m=float(resolution_m))
    last = masses[observed - 1]
    dtype = last.dtype if np.issubdtype(last.dtype, np.floating) else np.dtype(np.float64)
    if vacated is not None:
        if ego_mask is None:
            raise ValueError("vacated masses need the ego_mask they fill")
        m_o, m_f = check_vacated_masses(vacated)
    if ego_mask is not None:
        ego_mask = np.asarray(ego_mask, dtype=bool)
        if ego_mask.shape != (height, width):
            raise ValueError(f"ego_mask must be ({height}, {width}), got {ego_mask.shape}")

    def prepared(grid: np.ndarray) -> np.ndarray:
        if ego_mask is None:
            return grid
        grid = grid.astype(dtype, copy=True)
        if vacated is None:
            grid[:, ego_mask] = 0.0
        else:
            grid[0, ego_mask], grid[1, ego_mask] = m_o, m_f
        return grid

    if sources is None:
        source = prepared(last)
    else:
        sources = np.asarray(sources)
        if sources.shape != (length - observed, *last.shape):
            raise ValueError(
                f"sources must be ({length - observed}, {', '.join(map(str, last.shape))}), "
                f"got {sources.shape}"
            )
    out = np.empty((length - observed, *last.shape), dtype=dtype)
    for k, t in enumerate(range(observed, length)):
        warped = warp_masses(
            source if sources is None else prepared(sources[k]),
            relative_se2(poses[observed - 1], poses[t]),
            spec,
            method,
            outside,
        )
        if ego_mask is not None:
            warped[:, ego_mask] = last[:, ego_mask]
        out[k] = warped
    return out


def constant_velocity_poses(poses, observed: int = 5) -> np.ndarray:
    """The window's poses with the future ones extrapolated from the observed ones only.

    The motion between the last two observed frames, ``M = inverse(P[k-2]) @ P[k-1]`` (the
    pose of frame ``k - 1`` in the vehicle frame of ``k - 2``, ``k = observed``), repeats
    every frame: ``P[k-1+n] = P[k-1] @ M^n``. On the ground plane that is constant speed and
    yaw rate (an arc); frames are taken as equally spaced (10 Hz). With one observed frame
    the ego stands still.

    Args:
        poses: ``(T, 4, 4)`` or ``(B, T, 4, 4)`` world-from-vehicle poses (metres); only the
            first ``observed`` are read.
        observed: number of observed frames.

    Returns float64 numpy of the input's shape: the observed poses unchanged, then the
    extrapolated ones.
    """
    poses = np.array(_numpy(poses), dtype=np.float64)
    if poses.ndim == 4:
        return np.stack([constant_velocity_poses(p, observed) for p in poses])
    if poses.ndim != 3 or poses.shape[1:] != (4, 4):
        raise ValueError(f"poses must be (T, 4, 4) or (B, T, 4, 4), got {poses.shape}")
    if not 1 <= observed <= poses.shape[0]:
        raise ValueError(f"observed must be in [1, {poses.shape[0]}], got {observed}")
    step = np.eye(4) if observed < 2 else np.linalg.inv(poses[observed - 2]) @ poses[observed - 1]
    for t in range(observed, poses.shape[0]):
        poses[t] = poses[t - 1] @ step
    return poses


def constant_velocity_last_frame(
    masses,
    poses,
    observed: int = 5,
    resolution_m: float = 1.0 / 3.0,
    method: str = "bilinear",
    ego_mask: np.ndarray | None = None,
    outside: str = "vacuous",
    vacated: tuple[float, float] | None = None,
):
    """:func:`ego_compensated_last_frame` with the future poses of
    :func:`constant_velocity_poses` instead of the recorded ones: no future information is
    used (arguments and result as there)."""
    future_poses = constant_velocity_poses(poses, observed)
    return ego_compensated_last_frame(
        masses, future_poses, observed, resolution_m, method, ego_mask, outside, vacated
    )


def _numpy(x):
    if _is_torch(x):
        return x.detach().cpu().numpy()
    return np.asarray(x)


__all__ = [
    "BASELINE_KINDS",
    "BORDER_SUFFIX",
    "OBJECT_BASELINES",
    "VACATED_SUFFIX",
    "baseline_settings",
    "check_vacated_masses",
    "constant_velocity_last_frame",
    "constant_velocity_poses",
    "ego_compensated_last_frame",
    "last_frame",
]
