"""Evidential occupancy grid maps (eOGM): Dempster-Shafer masses over the frame {O, F}.

Per cell three masses m(O), m(F), m(O, F) sum to 1; only ``(m_O, m_F)`` are stored, as a
channel axis of length 2 (``m_OF = 1 - m_O - m_F``). ``axis`` arguments name that channel
axis (default 0: arrays ``(2, ...)``; use ``axis=1`` for ``(T, 2, H, W)``).

The filter (:func:`evidential_ogms`) runs recursively from the first frame of a segment:
the previous posterior is warped into the current vehicle frame with the full pose
(mass-preserving bilinear resampling, cells entering the grid vacuous, the previous ego
footprint forgotten), aged (:func:`age_masses`), and combined with the current measurement
masses (:func:`measurement_masses`) by Dempster's rule (:func:`dempster_combine`).

Invariants of every function here: masses in [0, 1] and ``m_O + m_F <= 1`` (float error
clipped; float32 outputs are nudged so that the float32 sum never exceeds 1 either).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from dynocc.grids import Cell, GridSpec
from dynocc.grids.warp import (
    _inverse_rows,
    _sample_bilinear,
    _sample_nearest_pair,
    _source_uv,
    relative_se2,
    valid_mass_pair,
)

#: Below this value of ``1 - K`` the two bodies of evidence are in total conflict.
TOTAL_CONFLICT_EPS = 1e-12


def _finalise(m_o: np.ndarray, m_f: np.ndarray, dtype, axis: int) -> np.ndarray:
    """Stack (m_O, m_F) on ``axis`` as ``dtype`` with the invariants enforced."""
    return valid_mass_pair(m_o, m_f, dtype, axis)


def _float_dtype(*arrays: np.ndarray):
    dtype = np.result_type(*arrays)
    return dtype if np.issubdtype(dtype, np.floating) else np.dtype(np.float64)


def _channels(masses: np.ndarray, axis: int) -> tuple[np.ndarray, np.ndarray]:
    if masses.shape[axis] != 2:
        raise ValueError(f"axis {axis} of shape {masses.shape} must hold (m_O, m_F)")
    m_o, m_f = np.moveaxis(masses, axis, 0)
    return m_o.astype(np.float64), m_f.astype(np.float64)


def _check_measurement_masses(occupied_mass, free_mass, ego_occupied_mass) -> None:
    for name, value in (
        ("occupied_mass", occupied_mass),
        ("free_mass", free_mass),
        ("ego_occupied_mass", ego_occupied_mass),
    ):
        if not 0.0 <= value <= 1.0:
            raise ValueError(f"{name} must be in [0, 1], got {value}")


def measurement_masses(
    sgm: np.ndarray,
    occupied_mass: float = 0.95,
    free_mass: float = 0.95,
    ego_occupied_mass: float = 1.0,
    dtype=np.float32,
) -> np.ndarray:
    """``(2, H, W)`` (m_O, m_F), float32 by default, of one SGM ``(H, W)`` uint8 of ``Cell``.

    Occupied: m(O) = ``occupied_mass`` (m(O, F) the rest); free: m(F) = ``free_mass``;
    occluded: vacuous, m(O, F) = 1; ego: m(O) = ``ego_occupied_mass``.
    """
    _check_measurement_masses(occupied_mass, free_mass, ego_occupied_mass)
    sgm = np.asarray(sgm)
    masses = np.zeros((2, *sgm.shape), dtype)
    masses[0][sgm == Cell.OCCUPIED] = occupied_mass
    masses[0][sgm == Cell.EGO] = ego_occupied_mass
    masses[1][sgm == Cell.FREE] = free_mass
    return masses


def age_masses(masses: np.ndarray, alpha: float = 0.9, axis: int = 0) -> np.ndarray:
    """Information aging (prediction step) of (m_O, m_F) masses, same shape and dtype.

    ``m_O- = min(alpha * m_O, 1 - m_F)``, ``m_F- = min(alpha * m_F, 1 - m_O)``: with
    ``alpha`` in [0, 1] the discounted mass moves to m(O, F). ``alpha = 1`` keeps the
    evidence, ``alpha = 0`` forgets it.
    """
    if not 0.0 <= alpha <= 1.0:
        raise ValueError(f"alpha must be in [0, 1], got {alpha}")
    masses = np.asarray(masses)
    m_o, m_f = _channels(masses, axis)
    aged_o = np.minimum(alpha * m_o, 1.0 - m_f)
    aged_f = np.minimum(alpha * m_f, 1.0 - m_o)
    return _finalise(aged_o, aged_f, _float_dtype(masses), axis)


def dempster_combine(a: np.ndarray, b: np.ndarray, axis: int = 0) -> np.ndarray:
    """Dempster's rule of combination of two (m_O, m_F) mass arrays (broadcast).

    Conflict ``K = a_F * b_O + a_O * b_F`` (plus sign: the predecessor's code subtracted the
    two products and capped K at 0.99, which is not Dempster's rule). Then
    ``m_O = (a_O b_O + a_O b_OF + a_OF b_O) / (1 - K)`` and symmetrically for F.

    Total conflict (``1 - K <= TOTAL_CONFLICT_EPS``, e.g. a_O = 1 against b_F = 1, where the
    rule is undefined): the result is vacuous, m(O, F) = 1; two certain sources that
    contradict each other leave no usable evidence. Never NaN.
    """
    a = np.asarray(a)
    b = np.asarray(b)
    a_o, a_f = _channels(a, axis)
    b_o, b_f = _channels(b, axis)
    a_of = 1.0 - a_o - a_f
    b_of = 1.0 - b_o - b_f
    conflict = a_f * b_o + a_o * b_f
    normaliser = 1.0 - conflict
    total = normaliser <= TOTAL_CONFLICT_EPS
    safe = np.where(total, 1.0, normaliser)
    m_o = np.where(total, 0.0, (a_o * b_o + a_o * b_of + a_of * b_o) / safe)
    m_f = np.where(total, 0.0, (a_f * b_f + a_f * b_of + a_of * b_f) / safe)
    return _finalise(m_o, m_f, _float_dtype(a, b), axis)


def conflict_mass(a: np.ndarray, b: np.ndarray, axis: int = 0) -> np.ndarray:
    """Dempster conflict ``K = a_F * b_O + a_O * b_F`` of two (m_O, m_F) arrays, float64."""
    a_o, a_f = _channels(np.asarray(a), axis)
    b_o, b_f = _channels(np.asarray(b), axis)
    return a_f * b_o + a_o * b_f


def occupancy_probability(masses: np.ndarray, axis: int = 0) -> np.ndarray:
    """Pignistic occupancy probability ``p = 0.5 m_O + 0.5 (1 - m_F)``, in [0, 1].

    The channel axis is dropped: ``(2, H, W) -> (H, W)``, ``(T, 2, H, W)`` with ``axis=1``
    ``-> (T, H, W)``. Vacuous cells give 0.5. Float dtype of the input (float32 stays).
    """
    masses = np.asarray(masses)
    if masses.shape[axis] != 2:
        raise ValueError(f"axis {axis} of shape {masses.shape} must hold (m_O, m_F)")
    m_o, m_f = np.moveaxis(masses, axis, 0)
    return (0.5 * m_o + 0.5 * (1.0 - m_f)).astype(_float_dtype(masses), copy=False)


def evidential_update(
    posterior_prev: np.ndarray | None,
    sgm: np.ndarray,
    transform_to_from: np.ndarray | None,
    spec: GridSpec,
    alpha: float = 0.9,
    warp_method: str = "bilinear",
    occupied_mass: float = 0.95,
    free_mass: float = 0.95,
    ego_occupied_mass: float = 1.0,
    prev_ego_mask: np.ndarray | None = None,
) -> np.ndarray:
    """One filter step; ``(2, H, W)`` float64 posterior (m_O, m_F) in the current frame.

    Equal (to float rounding) to ``dempster_combine(age_masses(warp_masses(prior,
    transform_to_from, spec, warp_method), alpha), measurement_masses(sgm, ...))``, fused in
    one pass over the grid, where ``prior`` is ``posterior_prev`` made vacuous on
    ``prev_ego_mask``.

    Args:
        posterior_prev: ``(2, H, W)`` posterior of the previous frame in *its* vehicle frame,
            or None at the first frame of a segment (vacuous prior).
        sgm: ``(H, W)`` uint8 SGM of the current frame.
        transform_to_from: ``(3, 3)`` SE(2) from the previous vehicle frame to the current
            one (:func:`dynocc.grids.warp.relative_se2`); ignored when ``posterior_prev``
            is None.
        spec: grid geometry.
        alpha: aging factor.
        warp_method: ``"bilinear"`` or ``"nearest"`` (:func:`dynocc.grids.warp.warp_masses`).
        occupied_mass, free_mass, ego_occupied_mass: see :func:`measurement_masses`.
        prev_ego_mask: optional ``(H, W)`` bool, cells of ``posterior_prev`` (its frame) to
            forget before the warp, normally the previous frame's ego footprint.
    """
    _check_measurement_masses(occupied_mass, free_mass, ego_occupied_mass)
    if not 0.0 <= alpha <= 1.0:
        raise ValueError(f"alpha must be in [0, 1], got {alpha}")
    if warp_method not in ("bilinear", "nearest"):
        raise ValueError(f"unknown warp_method {warp_method!r}: 'bilinear' or 'nearest'")
    sgm = np.ascontiguousarray(sgm, dtype=np.uint8)
    if sgm.shape != spec.shape:
        raise ValueError(f"sgm shape {sgm.shape} != {spec.shape}")
    if posterior_prev is None:
        return measurement_masses(
            sgm, occupied_mass, free_mass, ego_occupied_mass, dtype=np.float64
        )
    prev = np.ascontiguousarray(posterior_prev, dtype=np.float64)
    if prev.shape != (2, *spec.shape):
        raise ValueError(f"posterior_prev must be (2, {spec.size}, {spec.size}), got {prev.shape}")
    if prev_ego_mask is not None:
        prev = prev.copy()
        prev[:, np.asarray(prev_ego_mask, dtype=bool)] = 0.0
    return _filter_step(
        prev,
        sgm,
        _inverse_rows(transform_to_from),
        spec.half_extent_m,
        spec.resolution_m,
        float(alpha),
        warp_method == "bilinear",
        float(occupied_mass),
        float(free_mass),
        float(ego_occupied_mass),
    )


@njit(cache=True)
def _clip_pair(m_o, m_f):
    """Scalar version of ``valid_mass_pair`` in float64."""
    m_o = min(max(m_o, 0.0), 1.0)
    m_f = min(max(m_f, 0.0), 1.0)
    scale = 1.0 / max(m_o + m_f, 1.0)
    return m_o * scale, m_f * scale


_CODE_FREE = np.uint8(Cell.FREE)
_CODE_OCCUPIED = np.uint8(Cell.OCCUPIED)
_CODE_EGO = np.uint8(Cell.EGO)


@njit(cache=True)
def _filter_step(
    prev, sgm, rows, half, res, alpha, bilinear, occupied_mass, free_mass, ego_occupied_mass
):
    """Fused warp (bilinear or nearest) + aging + Dempster combination with the measurement,
    per cell, in the same arithmetic as the separate numpy functions."""
    size = sgm.shape[0]
    warped = np.zeros((2, size, size))
    posterior = np.empty((2, size, size))
    for i in range(size):
        for j in range(size):
            u, v = _source_uv(rows, half, res, i, j)
            if bilinear:
                _sample_bilinear(prev, warped, i, j, u, v)
                m_o, m_f = warped[0, i, j], warped[1, i, j]
            else:
                m_o, m_f = _sample_nearest_pair(prev, u, v)
            m_o, m_f = _clip_pair(m_o, m_f)
            a_o, a_f = _clip_pair(min(alpha * m_o, 1.0 - m_f), min(alpha * m_f, 1.0 - m_o))
            cls = sgm[i, j]
            b_o = occupied_mass if cls == _CODE_OCCUPIED else 0.0
            b_o = ego_occupied_mass if cls == _CODE_EGO else b_o
            b_f = free_mass if cls == _CODE_FREE else 0.0
            a_of = 1.0 - a_o - a_f
            b_of = 1.0 - b_o - b_f
            normaliser = 1.0 - (a_f * b_o + a_o * b_f)
            if normaliser <= TOTAL_CONFLICT_EPS:
                posterior[0, i, j] = 0.0
                posterior[1, i, j] = 0.0
                continue
            c_o = (a_o * b_o + a_o * b_of + a_of * b_o) / normaliser
            c_f = (a_f * b_f + a_f * b_of + a_of * b_f) / normaliser
            posterior[0, i, j], posterior[1, i, j] = _clip_pair(c_o, c_f)
    return posterior


def evidential_ogms(
    sgms: np.ndarray,
    poses: np.ndarray,
    spec: GridSpec,
    alpha: float = 0.9,
    warp_method: str = "bilinear",
    occupied_mass: float = 0.95,
    free_mass: float = 0.95,
    ego_occupied_mass: float = 1.0,
    forget_past_ego: bool = True,
) -> np.ndarray:
    """``(T, 2, H, W)`` float32 posterior eOGMs (m_O, m_F) of one segment.

    Args:
        sgms: ``(T, H, W)`` uint8 SGMs of consecutive frames of one segment.
        poses: ``(T, 4, 4)`` world_from_vehicle poses, metres.
        spec: grid geometry.
        alpha: aging factor of the prediction step.
        warp_method: how the previous posterior is resampled (``"bilinear"``, default, or
            ``"nearest"``; see :func:`dynocc.grids.warp.warp_masses`).
        occupied_mass, free_mass, ego_occupied_mass: see :func:`measurement_masses`.
        forget_past_ego: make the previous frame's EGO cells vacuous before warping its
            posterior (default), as :func:`dynocc.grids.warp.warp_classes` does for SGMs:
            where the ego vehicle was is not an observation. With False, the ego's certain
            m(O) = 1 is carried along and, aged by ``alpha`` per frame, leaves an occupied
            trail behind a moving vehicle wherever the ground behind it stays occluded.

    Frame 0 is the measurement alone (vacuous prior); ego cells get ``ego_occupied_mass``
    in every frame. The recursion is carried in float64 and each frame is stored as float32.
    """
    sgms = np.asarray(sgms)
    poses = np.asarray(poses, dtype=np.float64)
    if sgms.ndim != 3 or sgms.shape[1:] != spec.shape:
        raise ValueError(f"sgms must be (T, {spec.size}, {spec.size}), got {sgms.shape}")
    if poses.shape != (sgms.shape[0], 4, 4):
        raise ValueError(f"poses must be ({sgms.shape[0]}, 4, 4), got {poses.shape}")
    out = np.empty((sgms.shape[0], 2, *spec.shape), np.float32)
    evidential_filter = EvidentialFilter(
        spec, alpha, warp_method, occupied_mass, free_mass, ego_occupied_mass, forget_past_ego
    )
    for t in range(sgms.shape[0]):
        out[t] = evidential_filter.update(sgms[t], poses[t])
    return out


class EvidentialFilter:
    """The recursive eOGM filter of :func:`evidential_ogms`, one frame at a time (the one
    implementation behind it and the streaming forecaster, :mod:`dynocc.runtime`).

    :meth:`update` takes the frame's ``(H, W)`` uint8 SGM and world_from_vehicle ``(4, 4)``
    pose and returns its ``(2, H, W)`` float32 posterior (m_O, m_F) in that frame's vehicle
    frame; the recursion itself is carried in float64. :meth:`reset` forgets everything (the
    next frame is a first frame); :meth:`age` applies the aging of ``frames`` frames without
    a measurement (e.g. dropped sweeps). Arguments as :func:`evidential_ogms`.
    """

    def __init__(
        self,
        spec: GridSpec,
        alpha: float = 0.9,
        warp_method: str = "bilinear",
        occupied_mass: float = 0.95,
        free_mass: float = 0.95,
        ego_occupied_mass: float = 1.0,
        forget_past_ego: bool = True,
    ) -> None:
        _check_measurement_masses(occupied_mass, free_mass, ego_occupied_mass)
        if not 0.0 <= alpha <= 1.0:
            raise ValueError(f"alpha must be in [0, 1], got {alpha}")
        self.spec = spec
        self.alpha = float(alpha)
        self.warp_method = warp_method
        self.occupied_mass = float(occupied_mass)
        self.free_mass = float(free_mass)
        self.ego_occupied_mass = float(ego_occupied_mass)
        self.forget_past_ego = forget_past_ego
        self.reset()

    def reset(self) -> None:
        self.posterior: np.ndarray | None = None  # (2, H, W) float64, previous vehicle frame
        self.pose: np.ndarray | None = None
        self.sgm: np.ndarray | None = None

    def age(self, frames: int) -> None:
        """Age the posterior by ``alpha ** frames`` (no-op before the first frame)."""
        if self.posterior is not None and frames > 0:
            self.posterior = age_masses(self.posterior, self.alpha**frames)

    def update(self, sgm: np.ndarray, pose: np.ndarray) -> np.ndarray:
        """``(2, H, W)`` float32 posterior of the frame with ``(H, W)`` uint8 ``sgm`` and
        world_from_vehicle ``(4, 4)`` ``pose`` (metres), in its vehicle frame."""
        pose = np.asarray(pose, dtype=np.float64)
        first = self.posterior is None
        self.posterior = evidential_update(
            self.posterior,
            sgm,
            None if first else relative_se2(self.pose, pose),
            self.spec,
            self.alpha,
            self.warp_method,
            self.occupied_mass,
            self.free_mass,
            self.ego_occupied_mass,
            prev_ego_mask=(self.sgm == Cell.EGO) if (not first and self.forget_past_ego) else None,
        )
        self.pose, self.sgm = pose, np.asarray(sgm)
        m_o, m_f = self.posterior
        return _finalise(m_o, m_f, np.float32, 0)


__all__ = [
    "TOTAL_CONFLICT_EPS",
    "EvidentialFilter",
    "age_masses",
    "conflict_mass",
    "dempster_combine",
    "evidential_ogms",
    "evidential_update",
    "measurement_masses",
    "occupancy_probability",
]
