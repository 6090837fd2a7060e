"""Evidential (Dempster-Shafer) occupancy grids: masses, aging, combination, filter."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dynocc.grids import Cell, GridSpec
from dynocc.grids.evidential import (
    age_masses,
    conflict_mass,
    dempster_combine,
    evidential_ogms,
    evidential_update,
    measurement_masses,
    occupancy_probability,
)
from dynocc.grids.warp import se2_matrix

SPEC = GridSpec()


def _pair(m_o, m_f):
    return np.array([m_o, m_f], dtype=np.float64)


def _pose(x, y, yaw):
    pose = np.eye(4)
    c, s = math.cos(yaw), math.sin(yaw)
    pose[:2, :2] = [[c, -s], [s, c]]
    pose[:2, 3] = (x, y)
    return pose


def _random_masses(rng, shape, dtype=np.float64):
    """Valid (m_O, m_F) of ``shape``, with many certain and vacuous entries."""
    m = rng.dirichlet([0.3, 0.3, 0.3], shape).transpose(-1, *range(len(shape)))[:2]
    m[:, rng.random(shape) < 0.1] = 0.0
    certain = rng.random(shape) < 0.1
    m[0, certain], m[1, certain] = 1.0, 0.0
    m[0, rng.random(shape) < 0.05], m[1, rng.random(shape) < 0.05] = 0.0, 0.0
    total = m.sum(axis=0)
    m = m / np.maximum(total, 1.0)
    return m.astype(dtype)


def _assert_valid(m):
    assert np.isfinite(m).all()
    assert m.min() >= 0.0 and m.max() <= 1.0
    assert (m[0].astype(np.float64) + m[1].astype(np.float64) <= 1.0).all()
    assert (m[0] + m[1] <= 1).all()  # also in the stored dtype


def test_measurement_masses():
    sgm = np.array([[Cell.OCCLUDED, Cell.FREE, Cell.OCCUPIED, Cell.EGO]], np.uint8)
    m = measurement_masses(sgm)
    assert m.shape == (2, 1, 4) and m.dtype == np.float32
    np.testing.assert_allclose(m[0, 0], [0.0, 0.0, 0.95, 1.0])
    np.testing.assert_allclose(m[1, 0], [0.0, 0.95, 0.0, 0.0])
    m = measurement_masses(sgm, occupied_mass=0.7, free_mass=0.6, ego_occupied_mass=0.9)
    np.testing.assert_allclose(m[:, 0], [[0, 0, 0.7, 0.9], [0, 0.6, 0, 0]], rtol=1e-6)
    with pytest.raises(ValueError):
        measurement_masses(sgm, occupied_mass=1.2)


def test_dempster_conflict_uses_plus_sign_hand_computed():
    a, b = _pair(0.6, 0.3), _pair(0.2, 0.5)  # a_OF = 0.1, b_OF = 0.3
    # K = a_F b_O + a_O b_F = 0.3 * 0.2 + 0.6 * 0.5 = 0.36 (a minus sign would give -0.24)
    assert conflict_mass(a, b) == pytest.approx(0.36)
    m = dempster_combine(a, b)
    # m_O = (0.6 * 0.2 + 0.6 * 0.3 + 0.1 * 0.2) / 0.64, m_F = (0.15 + 0.09 + 0.05) / 0.64
    np.testing.assert_allclose(m, [0.32 / 0.64, 0.29 / 0.64], rtol=1e-12)

    # Strongly conflicting evidence is normalised: O 0.95 against F 0.95.
    a, b = _pair(0.95, 0.0), _pair(0.0, 0.95)
    assert conflict_mass(a, b) == pytest.approx(0.9025)
    m = dempster_combine(a, b)
    np.testing.assert_allclose(m, [0.0475 / 0.0975, 0.0475 / 0.0975], rtol=1e-12)
    assert m.sum() <= 1.0


def test_total_conflict_gives_vacuous_without_nan():
    m = dempster_combine(_pair(1.0, 0.0), _pair(0.0, 1.0))
    np.testing.assert_array_equal(m, [0.0, 0.0])
    m = dempster_combine(_pair(0.0, 1.0), _pair(1.0, 0.0))
    np.testing.assert_array_equal(m, [0.0, 0.0])
    # Arrays: total conflict only where it happens.
    a = np.array([[1.0, 1.0], [0.0, 0.0]])  # (2, 2): cells (O=1) and (O=1)
    b = np.array([[0.0, 0.9], [1.0, 0.0]])  # cells (F=1) and (O=0.9)
    m = dempster_combine(a, b)
    np.testing.assert_array_equal(m[:, 0], [0.0, 0.0])
    np.testing.assert_allclose(m[:, 1], [1.0, 0.0])
    # Near total conflict stays finite and valid.
    m = dempster_combine(_pair(1.0 - 1e-9, 0.0), _pair(0.0, 1.0 - 1e-9))
    _assert_valid(m)


def test_combination_properties_on_random_masses():
    rng = np.random.default_rng(0)
    for dtype in (np.float64, np.float32):
        a = _random_masses(rng, (64, 64), dtype)
        b = _random_masses(rng, (64, 64), dtype)
        m = dempster_combine(a, b)
        assert m.dtype == dtype and m.shape == a.shape
        _assert_valid(m)
        np.testing.assert_allclose(m, dempster_combine(b, a), atol=1e-6)  # commutative
        vacuous = np.zeros_like(a)
        np.testing.assert_allclose(dempster_combine(vacuous, b), b, atol=1e-6)  # neutral
        _assert_valid(age_masses(a, 0.9))


def test_aging_decays_by_alpha():
    np.testing.assert_allclose(age_masses(_pair(0.8, 0.0)), [0.72, 0.0])
    np.testing.assert_allclose(age_masses(_pair(0.0, 0.5), alpha=0.5), [0.0, 0.25])
    np.testing.assert_allclose(age_masses(_pair(0.5, 0.5)), [0.45, 0.45])
    np.testing.assert_allclose(age_masses(_pair(0.3, 0.7), alpha=1.0), [0.3, 0.7])
    np.testing.assert_array_equal(age_masses(_pair(0.3, 0.7), alpha=0.0), [0.0, 0.0])
    # Channel axis 1 for (T, 2, H, W).
    stack = np.broadcast_to(_pair(0.8, 0.1)[None, :, None, None], (3, 2, 4, 4))
    np.testing.assert_allclose(age_masses(stack, axis=1)[:, 0], 0.72)
    with pytest.raises(ValueError):
        age_masses(_pair(0.1, 0.1), alpha=1.5)


def test_occupancy_probability_values():
    masses = np.array([[0.0, 1.0, 0.0, 0.95, 0.6], [0.0, 0.0, 1.0, 0.0, 0.3]])
    np.testing.assert_allclose(occupancy_probability(masses), [0.5, 1.0, 0.0, 0.975, 0.65])
    stack = np.zeros((3, 2, 4, 4), np.float32)
    p = occupancy_probability(stack, axis=1)
    assert p.shape == (3, 4, 4) and p.dtype == np.float32 and (p == 0.5).all()


def test_vacuous_stays_vacuous_without_evidence():
    rng = np.random.default_rng(1)
    sgms = np.zeros((6, *SPEC.shape), np.uint8)  # all occluded
    poses = np.stack([_pose(*rng.uniform(-3, 3, 2), rng.uniform(-1, 1)) for _ in range(6)])
    ogms = evidential_ogms(sgms, poses, SPEC)
    assert ogms.shape == (6, 2, *SPEC.shape) and ogms.dtype == np.float32
    assert (ogms == 0).all()


def test_repeated_occupied_evidence_converges_with_ego_motion():
    # A static occupied cell seen while the ego drives one cell per frame along x: the
    # warp maps cell centres onto cell centres, so the evidence stays in one world cell.
    res, frames = SPEC.resolution_m, 10
    poses = np.stack([_pose(t * res, 0.0, 0.0) for t in range(frames)])
    sgms = np.zeros((frames, *SPEC.shape), np.uint8)
    world_row = 30  # row of the cell in frame 0
    for t in range(frames):
        sgms[t, world_row + t, 70] = Cell.OCCUPIED  # the cell drifts back as the ego advances
        sgms[t, world_row + t + 1 :, 70] = Cell.FREE
    ogms = evidential_ogms(sgms, poses, SPEC)
    m_o = np.array([ogms[t, 0, world_row + t, 70] for t in range(frames)])
    assert m_o[0] == pytest.approx(0.95)
    assert np.all(np.diff(m_o) >= -1e-7)
    assert m_o[-1] > 0.99
    # Fixed point of m = 1 - 0.05 (1 - 0.9 m): 0.95 / 0.955.
    assert m_o[-1] == pytest.approx(0.95 / 0.955, abs=1e-4)
    free = ogms[-1, 1, world_row + frames :, 70]
    assert (free > 0.99).all()
    for t in range(frames):
        _assert_valid(ogms[t])


def test_filter_invariants_and_first_frame_on_random_sequences():
    rng = np.random.default_rng(2)
    frames = 8
    sgms = rng.integers(0, 4, (frames, *SPEC.shape)).astype(np.uint8)
    poses = np.stack([_pose(1.1 * t, 0.3 * math.sin(t), 0.07 * t) for t in range(frames)])
    ogms = evidential_ogms(sgms, poses, SPEC)
    np.testing.assert_allclose(ogms[0], measurement_masses(sgms[0]), atol=1e-7)
    for t in range(frames):
        _assert_valid(ogms[t])
    p = occupancy_probability(ogms, axis=1)
    assert p.min() >= 0 and p.max() <= 1
    # Ego cells are certain occupancy in every frame.
    ego = sgms == Cell.EGO
    np.testing.assert_allclose(ogms[:, 0][ego], 1.0)
    nearest = evidential_ogms(sgms, poses, SPEC, warp_method="nearest")
    for t in range(frames):
        _assert_valid(nearest[t])


def test_cells_entering_the_grid_start_vacuous():
    # Frame 0 sees everything free; the ego then drives 5 m forward and sees nothing.
    sgms = np.stack([np.full(SPEC.shape, Cell.FREE, np.uint8), np.zeros(SPEC.shape, np.uint8)])
    poses = np.stack([_pose(0, 0, 0), _pose(5.0, 0, 0)])
    ogms = evidential_ogms(sgms, poses, SPEC)
    entering = int(5.0 / SPEC.resolution_m)  # front rows had no past cell
    assert (ogms[1, :, :entering] == 0).all()
    # The rest carries the aged free evidence.
    np.testing.assert_allclose(ogms[1, 1, entering + 1 :], 0.9 * 0.95, rtol=1e-6)
    np.testing.assert_allclose(ogms[1, 0], 0.0)


def test_evidential_update_step_matches_filter():
    rng = np.random.default_rng(3)
    sgms = rng.integers(0, 3, (2, *SPEC.shape)).astype(np.uint8)
    poses = np.stack([_pose(0, 0, 0), _pose(0.7, 0.2, 0.1)])
    from dynocc.grids.warp import relative_se2

    first = evidential_update(None, sgms[0], None, SPEC)
    second = evidential_update(first, sgms[1], relative_se2(poses[0], poses[1]), SPEC)
    np.testing.assert_allclose(evidential_ogms(sgms, poses, SPEC)[1], second, atol=1e-6)
    # Identity motion, equal measurements: combining twice sharpens the evidence.
    same = evidential_update(first, sgms[0], se2_matrix(0, 0, 0), SPEC)
    occupied = sgms[0] == Cell.OCCUPIED
    assert (same[0][occupied] > first[0][occupied]).all()


@pytest.mark.parametrize("method", ["bilinear", "nearest"])
def test_fused_update_equals_composition_of_steps(method):
    from dynocc.grids.warp import warp_masses

    rng = np.random.default_rng(4)
    prev = _random_masses(rng, SPEC.shape)
    sgm = rng.integers(0, 4, SPEC.shape).astype(np.uint8)
    transform = se2_matrix(0.9, -0.35, 0.12)
    ego_before = rng.random(SPEC.shape) < 0.05
    for mask in (None, ego_before):
        fused = evidential_update(
            prev, sgm, transform, SPEC, alpha=0.8, warp_method=method, prev_ego_mask=mask
        )
        prior = prev.copy()
        if mask is not None:
            prior[:, mask] = 0.0
        composed = dempster_combine(
            age_masses(warp_masses(prior, transform, SPEC, method=method), alpha=0.8),
            measurement_masses(sgm, dtype=np.float64),
        )
        np.testing.assert_allclose(fused, composed, atol=1e-12)
        _assert_valid(fused)


def test_past_ego_footprint_leaves_no_trail():
    from dynocc.grids.raytrace import ego_footprint_mask

    ego = ego_footprint_mask(SPEC)
    frames = 6
    sgms = np.where(ego, Cell.EGO, Cell.OCCLUDED).astype(np.uint8)[None].repeat(frames, 0)
    poses = np.stack([_pose(0.5 * t, 0.0, 0.0) for t in range(frames)])  # 0.5 m per frame
    ogms = evidential_ogms(sgms, poses, SPEC)
    np.testing.assert_allclose(ogms[:, 0][:, ego], 1.0)
    assert (ogms[:, :, ~ego] == 0).all()  # nothing behind the vehicle
    trail = evidential_ogms(sgms, poses, SPEC, forget_past_ego=False)
    behind = ~ego & (trail[-1, 0] > 0.5)
    assert behind.sum() > 10  # the predecessor-like behaviour: an occupied ghost trail
