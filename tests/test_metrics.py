"""Metrics of occupancy prediction (MSE, dynamic MSE, Image Similarity, SE) and baselines.

The metrics' plug-in machinery (registry, evaluation, report) is tested in
``tests/test_metric_plugins.py``."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from dynocc.baselines import (
    constant_velocity_last_frame,
    constant_velocity_poses,
    ego_compensated_last_frame,
    last_frame,
)
from dynocc.grids import GridSpec
from dynocc.metrics import (
    FREE,
    OCCUPIED,
    UNKNOWN,
    OccupancyPredictionMetrics,
    classify_occupancy,
    dynamic_mse_per_step,
    horizon_seconds,
    image_similarity,
    image_similarity_per_step,
    manhattan_distance_transform,
    mse_per_step,
    occupancy_probability,
    prediction_metrics,
    sequence_metrics,
    standard_error,
    summarize,
)

# ----------------------------------------------------------------------------- helpers


def brute_force_l1(features: np.ndarray) -> np.ndarray:
    """O(n^2) reference: min over feature cells of |i - k| + |j - l|."""
    h, w = features.shape
    ii, jj = np.meshgrid(np.arange(h), np.arange(w), indexing="ij")
    fk, fl = np.nonzero(features)
    if fk.size == 0:
        return np.full((h, w), np.inf)
    d = np.abs(ii[..., None] - fk) + np.abs(jj[..., None] - fl)
    return d.min(axis=-1).astype(np.float64)


def brute_force_is(a: np.ndarray, b: np.ndarray, rule: str = "reference") -> float:
    """Image Similarity of two class maps from brute-force distances, written from the rule's
    definition: ``"reference"`` charges H + W for each direction of a class either map
    lacks; ``"once"`` charges H + W once for a class in one map only, 0 if in neither."""
    penalty = a.shape[0] + a.shape[1]
    total = 0.0
    for c in (FREE, UNKNOWN, OCCUPIED):
        in_a, in_b = a == c, b == c
        if in_a.any() and in_b.any():
            total += brute_force_l1(in_b)[in_a].mean() + brute_force_l1(in_a)[in_b].mean()
        elif rule == "reference":
            total += 2 * penalty
        elif in_a.any() != in_b.any():
            total += penalty
    return total


def random_masses(rng, shape) -> np.ndarray:
    """Valid (m_O, m_F) masses ``(*shape[:-3], 2, H, W)`` with all three classes of p."""
    m_o = rng.uniform(0, 1, shape[:-3] + shape[-2:])
    m_f = rng.uniform(0, 1, m_o.shape) * (1 - m_o)
    return np.stack([m_o, m_f], axis=-3)


def pose(x_m: float, y_m: float, yaw_rad: float = 0.0) -> np.ndarray:
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    out = np.eye(4)
    out[:2, :2] = [[c, -s], [s, c]]
    out[:2, 3] = [x_m, y_m]
    return out


def probability_map(p: float, shape=(12, 10)) -> np.ndarray:
    return np.full(shape, p)


# ----------------------------------------------------------------------------- MSE


def test_occupancy_probability_numpy_and_torch():
    masses = np.array([[[[1.0]], [[0.0]]], [[[0.0]], [[1.0]]], [[[0.0]], [[0.0]]]])  # (3,2,1,1)
    expected = np.array([1.0, 0.0, 0.5])
    assert occupancy_probability(masses)[:, 0, 0] == pytest.approx(expected)
    torch_p = occupancy_probability(torch.from_numpy(masses))
    assert torch.is_tensor(torch_p) and torch_p[:, 0, 0].numpy() == pytest.approx(expected)


def test_mse_of_known_arrays():
    pred = np.zeros((2, 3, 2, 2))  # (B, S, H, W)
    target = np.zeros((2, 3, 2, 2))
    target[0, 1, 0, 0] = 1.0  # one cell off by 1 out of 4: 0.25
    target[1, 2] = 0.5  # every cell off by 0.5: 0.25
    expected = np.zeros((2, 3))
    expected[0, 1] = 0.25
    expected[1, 2] = 0.25
    np.testing.assert_allclose(mse_per_step(pred, target), expected)
    torch_values = mse_per_step(torch.from_numpy(pred), torch.from_numpy(target))
    np.testing.assert_allclose(torch_values.numpy(), expected)


def test_dynamic_mse_by_hand():
    pred = np.array([[0.9, 0.1], [0.5, 0.2]])
    target = np.array([[1.0, 0.0], [0.0, 0.7]])
    mask = np.array([[True, False], [True, False]])
    # masked: pred (0.9, 0, 0.5, 0) vs target (1, 0, 0, 0): (0.01 + 0.25) / 4 cells
    assert dynamic_mse_per_step(pred, target, mask) == pytest.approx(0.26 / 4)
    assert dynamic_mse_per_step(pred, target, np.zeros((2, 2))) == 0.0
    assert dynamic_mse_per_step(pred, target, np.ones((2, 2))) == pytest.approx(
        mse_per_step(pred, target)
    )
    torch_value = dynamic_mse_per_step(
        torch.from_numpy(pred), torch.from_numpy(target), torch.from_numpy(mask)
    )
    assert float(torch_value) == pytest.approx(0.26 / 4)


# ----------------------------------------------------------------------------- IS


def test_classify_thresholds():
    p = np.array([0.0, 0.1999, 0.2, 0.5, 0.8499, 0.85, 1.0])
    assert classify_occupancy(p).tolist() == [
        FREE,
        FREE,
        UNKNOWN,
        UNKNOWN,
        UNKNOWN,
        OCCUPIED,
        OCCUPIED,
    ]


@pytest.mark.parametrize(
    "shape, density", [((9, 9), 0.02), ((17, 23), 0.1), ((32, 32), 0.5), ((5, 40), 0.2)]
)
def test_manhattan_transform_is_exact(shape, density):
    rng = np.random.default_rng(int(shape[0] * 100 + density * 1000))
    for _ in range(5):
        features = rng.uniform(size=shape) < density
        features[rng.integers(shape[0]), rng.integers(shape[1])] = True
        np.testing.assert_array_equal(
            manhattan_distance_transform(features), brute_force_l1(features)
        )
    single = np.zeros(shape, bool)
    single[-1, 0] = True  # a corner: the largest distances
    np.testing.assert_array_equal(manhattan_distance_transform(single), brute_force_l1(single))
    assert np.isinf(manhattan_distance_transform(np.zeros(shape, bool))).all()


def test_is_of_identical_maps():
    rng = np.random.default_rng(0)
    p = occupancy_probability(random_masses(rng, (2, 20, 20)))
    assert set(np.unique(classify_occupancy(p))) == {FREE, UNKNOWN, OCCUPIED}
    assert image_similarity(p, p) == 0.0, "all three classes present: 0 under both rules"
    assert image_similarity(p, p, missing_rule="once") == 0.0
    # Identical all-unknown 12 x 10 maps: free and occupied absent from both. The reference
    # code charges H + W = 22 for each direction of each: 4 x 22; the "once" rule nothing.
    unknown = probability_map(0.5)
    assert image_similarity(unknown, unknown) == 4 * 22
    assert image_similarity(unknown, unknown, missing_rule="once") == 0.0


@pytest.mark.parametrize("dx, dy", [(3, 0), (0, -2), (4, 5), (-1, 1)])
def test_is_of_shifted_single_cell(dx, dy):
    h, w = 12, 10
    a = probability_map(0.0, (h, w))  # all free
    b = probability_map(0.0, (h, w))
    a[5, 4] = 1.0
    b[5 + dy, 4 + dx] = 1.0
    # occupied: one cell each way at |dx| + |dy|; free: the one free cell of each map that is
    # occupied in the other is 1 away from a free cell, the other N - 2 are at 0, mean over
    # N - 1 free cells; unknown: absent from both maps.
    n = h * w
    expected = 2 * (abs(dx) + abs(dy)) + 2 * (1 / (n - 1))
    assert image_similarity(a, b, missing_rule="once") == pytest.approx(expected)
    assert image_similarity(b, a, missing_rule="once") == pytest.approx(expected)
    # the reference rule also charges the unknown class, absent from both: 2 (H + W)
    assert image_similarity(a, b) == pytest.approx(expected + 2 * (h + w))


def test_is_only_occupied_class_differs():
    # left half free, right half unknown, one occupied cell in the unknown half of each map
    # at (10, 12) and (3, 13): occupied 8 cells apart both ways; unknown: each map's unknown
    # cell under the other's occupied one is 1 away, the other 126 at 0; free identical
    a = probability_map(0.5, (16, 16))
    a[:, :8] = 0.0
    b = a.copy()
    a[10, 12] = 0.9
    b[3, 13] = 0.9
    unknown_term = 2 * (1 / (16 * 8 - 1))  # each map's unknown cell under the other's occupied one
    assert image_similarity(a, b) == pytest.approx(2 * (7 + 1) + unknown_term)


def test_is_missing_class_penalty():
    h, w = 12, 10
    a = probability_map(0.0, (h, w))  # no occupied cell
    b = probability_map(0.0, (h, w))
    b[2, 3] = 1.0
    # free: a -> b has the cell (2, 3) at 1 (mean 1 / N), b -> a all 0. Unknown is absent
    # from both maps, occupied present in b only.
    free_term = 1 / (h * w)
    # "once": occupied costs H + W once (both directions together); unknown costs nothing
    once = (h + w) + free_term
    assert image_similarity(a, b, missing_rule="once") == pytest.approx(once)
    assert image_similarity(b, a, missing_rule="once") == pytest.approx(once)
    assert image_similarity(a, b, missing_penalty=7.0, missing_rule="once") == pytest.approx(
        7.0 + free_term
    )
    assert image_similarity(a, a.copy(), missing_rule="once") == 0.0
    # reference: each direction of occupied (missing from one map) and of unknown (missing
    # from both) costs H + W: 2 (H + W) each, 4 (H + W) = 88 in all
    assert image_similarity(a, b) == pytest.approx(4 * (h + w) + free_term)
    assert image_similarity(b, a) == pytest.approx(4 * (h + w) + free_term)
    assert image_similarity(a, b, missing_penalty=7.0) == pytest.approx(4 * 7.0 + free_term)
    assert image_similarity(a, a.copy()) == pytest.approx(4 * (h + w)), "unknown, occupied absent"


def test_is_rules_differ_exactly_by_the_missing_classes_on_128_grids():
    """The two rules' difference on 128 x 128 maps, as the issue states: 512 when both maps
    lack the unknown class, 256 more when the prediction has no occupied cell."""
    target = np.zeros((128, 128))
    target[40:50, 60:70] = 1.0  # free and occupied, no unknown
    prediction = np.zeros((128, 128))  # free only
    both = image_similarity(prediction, target) - image_similarity(
        prediction, target, missing_rule="once"
    )
    assert both == pytest.approx(512 + 256)
    full = target.copy()
    full[0, 0] = 0.5  # all three classes in both maps: the rules agree
    assert image_similarity(full, full) == image_similarity(full, full, missing_rule="once") == 0.0


def test_is_matches_brute_force_on_random_maps():
    rng = np.random.default_rng(3)
    maps = occupancy_probability(random_masses(rng, (6, 2, 14, 11)))
    values = image_similarity_per_step(maps[:3], maps[3:])
    assert values.shape == (3,)
    for k in range(3):
        expected = brute_force_is(classify_occupancy(maps[k]), classify_occupancy(maps[3 + k]))
        assert values[k] == pytest.approx(expected)
    # maps with classes missing, under both rules
    sparse = occupancy_probability(random_masses(rng, (4, 2, 9, 13)))
    sparse[0][sparse[0] >= 0.85] = 0.5  # no occupied cell
    sparse[1][(sparse[1] >= 0.2) & (sparse[1] < 0.85)] = 0.0  # no unknown cell
    for rule in ("reference", "once"):
        for x, y in ((0, 1), (0, 2), (1, 3), (2, 2)):
            expected = brute_force_is(
                classify_occupancy(sparse[x]), classify_occupancy(sparse[y]), rule
            )
            assert image_similarity(sparse[x], sparse[y], missing_rule=rule) == pytest.approx(
                expected
            )
    torch_values = image_similarity_per_step(torch.from_numpy(maps[:3]), torch.from_numpy(maps[3:]))
    np.testing.assert_allclose(torch_values, values)


# ----------------------------------------------------------------------------- SE, summary


def test_standard_error_known_sample():
    values = np.array([1.0, 2.0, 3.0, 4.0])
    assert standard_error(values) == pytest.approx(math.sqrt(5 / 3) / 2)
    assert math.isnan(standard_error(np.array([2.0])))
    per_sequence = np.array([[1.0, 10.0], [3.0, 14.0]])
    np.testing.assert_allclose(standard_error(per_sequence, axis=0), [1.0, 2.0])
    assert np.isnan(standard_error(per_sequence[:1], axis=0)).all()


def test_summarize():
    per_sequence = np.array([[1.0, 3.0], [3.0, 5.0], [5.0, 7.0]])  # (N=3, S=2)
    summary = summarize(per_sequence)
    assert summary["n"] == 3
    assert summary["mean"] == pytest.approx(4.0)
    assert summary["se"] == pytest.approx(2.0 / math.sqrt(3))  # sequence means 2, 4, 6
    np.testing.assert_allclose(summary["mean_per_step"], [3.0, 5.0])
    np.testing.assert_allclose(summary["se_per_step"], [2 / math.sqrt(3)] * 2)
    assert math.isnan(summarize(per_sequence[:1])["se"])
    np.testing.assert_allclose(horizon_seconds(3), [0.1, 0.2, 0.3])


# ----------------------------------------------------------------------------- accumulator


def test_accumulator_equals_pure_functions():
    rng = np.random.default_rng(7)
    batches = []
    for size in (2, 3):
        pred = random_masses(rng, (size, 4, 2, 16, 16))
        target = random_masses(rng, (size, 4, 2, 16, 16))
        target[..., 4:8, 4:8] = pred[..., 4:8, 4:8]  # some agreement
        mask = rng.uniform(size=(size, 4, 1, 16, 16)) < 0.1
        batches.append((pred, target, mask))
    metric = OccupancyPredictionMetrics()
    for pred, target, mask in batches:
        metric.update(
            torch.from_numpy(pred).float(),
            torch.from_numpy(target).float(),
            torch.from_numpy(mask).float(),
        )
    result = metric.compute()
    assert int(result["num_sequences"]) == 5
    pure = [sequence_metrics(p.astype(np.float32), t.astype(np.float32), m) for p, t, m in batches]
    per_sequence = metric.per_sequence()
    for name in ("mse", "dynamic_mse", "image_similarity"):
        values = np.concatenate([values[name] for values in pure])
        assert values.shape == (5, 4)
        np.testing.assert_allclose(per_sequence[name].numpy(), values, rtol=1e-12)
        summary = summarize(values)
        assert float(result[name]) == pytest.approx(summary["mean"])
        assert float(result[f"{name}_se"]) == pytest.approx(summary["se"])
        np.testing.assert_allclose(result[f"{name}_per_step"].numpy(), summary["mean_per_step"])
        np.testing.assert_allclose(result[f"{name}_se_per_step"].numpy(), summary["se_per_step"])
    assert float(result["image_similarity"]) > 0
    metric.reset()
    with pytest.raises(RuntimeError):
        metric.per_sequence()
    fast = OccupancyPredictionMetrics(
        [m for m in prediction_metrics() if m.name in ("mse", "dynamic_mse")]
    )
    fast.update(*(torch.from_numpy(x).float() for x in batches[0]))
    assert fast.names == ("mse", "dynamic_mse") and "image_similarity" not in fast.compute()


# ----------------------------------------------------------------------------- baselines


def static_world_window(ego_poses: list[np.ndarray], spec: GridSpec, observed: int):
    """eOGMs ``(T, 2, H, W)`` of a static world (an occupied block and a free patch, the rest
    vacuous) seen from ``ego_poses``, built from world coordinates, not by a warp."""
    # the world: cell centres of frame observed - 1 around a block 5 m ahead, 2 m to the left
    x, y = spec.cell_centers()
    reference = ego_poses[observed - 1]
    occupied = (np.abs(x - 5.0) < 1.0) & (np.abs(y - 2.0) < 0.7)
    free = (np.abs(x - 5.0) < 2.5) & (np.abs(y - 2.0) < 2.0) & ~occupied
    frames = []
    for world_from_vehicle in ego_poses:
        vehicle_from_ref = np.linalg.inv(world_from_vehicle) @ reference
        masses = np.zeros((2, *spec.shape), np.float32)
        for channel, cells in ((0, occupied), (1, free)):
            points = np.stack([x[cells], y[cells], np.zeros(cells.sum()), np.ones(cells.sum())])
            moved = vehicle_from_ref @ points
            i, j = spec.cell_of(moved[0], moved[1])
            keep = (i >= 0) & (i < spec.size) & (j >= 0) & (j < spec.size)
            masses[channel, i[keep], j[keep]] = 0.95
        frames.append(masses)
    return np.stack(frames)


def test_last_frame_shapes():
    rng = np.random.default_rng(1)
    window = random_masses(rng, (20, 2, 8, 8)).astype(np.float32)
    predicted = last_frame(window, observed=5)
    assert predicted.shape == (15, 2, 8, 8) and predicted.dtype == np.float32
    assert (predicted == window[4]).all()
    batch = torch.from_numpy(np.stack([window, window[::-1].copy()]))
    predicted_batch = last_frame(batch, observed=5)
    assert predicted_batch.shape == (2, 15, 2, 8, 8)
    assert torch.equal(predicted_batch[1, 7], batch[1, 4])
    with pytest.raises(ValueError):
        last_frame(window, observed=20)


def test_ego_compensated_last_frame_translating_ego():
    spec = GridSpec(size=48, resolution_m=1.0 / 3.0)
    res, observed, length = spec.resolution_m, 5, 20
    # forward 1 cell per frame and left 1 cell every frame: the world moves down and right
    poses = [pose(t * res, t * res, 0.0) for t in range(length)]
    window = static_world_window(poses, spec, observed)
    # the construction follows the grid convention: a shift of whole cells down and right
    np.testing.assert_array_equal(
        window[observed + 2][:, 3:, 3:], window[observed - 1][:, :-3, :-3]
    )

    predicted = ego_compensated_last_frame(window, np.stack(poses), observed, res)
    assert predicted.shape == (15, 2, 48, 48) and predicted.dtype == np.float32
    truth = window[observed:]
    np.testing.assert_allclose(predicted, truth, atol=1e-6)  # the block lands where it is
    naive = last_frame(window, observed)
    truth_p = occupancy_probability(truth)
    comp_mse = mse_per_step(occupancy_probability(predicted), truth_p)
    naive_mse = mse_per_step(occupancy_probability(naive), truth_p)
    assert comp_mse.max() < 1e-10 and naive_mse.min() > 1e-3
    is_comp = image_similarity_per_step(occupancy_probability(predicted), truth_p)
    is_naive = image_similarity_per_step(occupancy_probability(naive), truth_p)
    assert is_comp.max() == 0.0 and (is_naive > 1.0).all()

    # batch, torch, nearest: same answer
    batch = torch.from_numpy(np.stack([window, window]))
    out = ego_compensated_last_frame(
        batch, torch.from_numpy(np.stack([poses, poses])), observed, res, "nearest"
    )
    assert torch.is_tensor(out) and out.shape == (2, 15, 2, 48, 48) and out.dtype == torch.float32
    np.testing.assert_allclose(out[1].numpy(), truth, atol=1e-6)


def test_ego_compensated_last_frame_turning_ego():
    spec = GridSpec(size=32, resolution_m=0.5)
    observed = 2
    # the ego turns 90 degrees left on the spot: what was ahead is now on the right
    poses = np.stack([pose(0, 0, 0), pose(0, 0, 0), pose(0, 0, math.pi / 2)])
    window = static_world_window(list(poses), spec, observed)
    np.testing.assert_array_equal(window[2], np.rot90(window[1], -1, axes=(-2, -1)))
    predicted = ego_compensated_last_frame(window, poses, observed, spec.resolution_m)
    np.testing.assert_allclose(predicted[0], window[2], atol=1e-6)
    rows, cols = np.nonzero(predicted[0, 0] > 0.5)
    # the block 5 m ahead, 2 m left (centres x 4.25 .. 5.75, y 1.75 .. 2.25) is now 2 m
    # ahead, 5 m right (x 1.75 .. 2.25, y -5.75 .. -4.25): rows 11, 12, columns 24 .. 27
    assert set(rows.tolist()) == {11, 12} and set(cols.tolist()) == {24, 25, 26, 27}


def test_ego_compensated_ego_mask():
    poses = np.stack([pose(t * 2.0, 0.0) for t in range(4)])
    window = np.zeros((4, 2, 16, 16), np.float32)
    ego = np.zeros((16, 16), bool)
    ego[7:9, 7:9] = True
    window[:, 0][:, ego] = 1.0
    plain = ego_compensated_last_frame(window, poses, 2, 1.0)
    kept = ego_compensated_last_frame(window, poses, 2, 1.0, ego_mask=ego)
    assert (plain[:, 0][:, ego] < 1).any()  # the footprint moved away with the world
    assert (kept[:, 0][:, ego] == 1.0).all() and kept[:, 0][:, ~ego].max() == 0.0


def test_vacated_masses_fill_the_cells_the_ego_leaves():
    """Driving 2 m (2 cells) a frame along x, the last frame's 2 x 2 footprint lies 2 and 4
    cells behind the ego in the future frames: with ``vacated`` those cells hold the given
    masses instead of vacuous ones, the ego's own cells stay the last frame's, and every
    other cell is the plain warp's."""
    poses = np.stack([pose(t * 2.0, 0.0) for t in range(4)])
    window = np.zeros((4, 2, 16, 16), np.float32)
    window[:, 1] = 0.9  # free around the ego
    ego = np.zeros((16, 16), bool)
    ego[7:9, 7:9] = True
    window[:, 0][:, ego], window[:, 1][:, ego] = 1.0, 0.0
    vacuous = ego_compensated_last_frame(window, poses, 2, 1.0, ego_mask=ego)
    filled = ego_compensated_last_frame(window, poses, 2, 1.0, ego_mask=ego, vacated=(0.1, 0.8))
    for k, behind in enumerate((2, 4)):  # future frames 2 and 3
        left = np.zeros_like(ego)
        left[7 + behind : 9 + behind, 7:9] = True  # row 0 is the front: behind is higher
        np.testing.assert_allclose(vacuous[k][:, left], 0.0)
        np.testing.assert_allclose(filled[k][0, left], 0.1, atol=1e-6)
        np.testing.assert_allclose(filled[k][1, left], 0.8, atol=1e-6)
        np.testing.assert_array_equal(filled[k][:, ego], window[1][:, ego])
        np.testing.assert_array_equal(filled[k][:, ~(left | ego)], vacuous[k][:, ~(left | ego)])
    # an integer window (0 / 1 masses) still gets the vacated masses, in float64
    as_int = ego_compensated_last_frame(
        window.round().astype(np.int64), poses, 2, 1.0, ego_mask=ego, vacated=(0.1, 0.8)
    )
    assert as_int.dtype == np.float64
    np.testing.assert_allclose(as_int[0][1, 9:11, 7:9], 0.8)
    with pytest.raises(ValueError, match="need the ego_mask"):
        ego_compensated_last_frame(window, poses, 2, 1.0, vacated=(0.1, 0.8))
    with pytest.raises(ValueError, match="summing to <= 1"):
        ego_compensated_last_frame(window, poses, 2, 1.0, ego_mask=ego, vacated=(0.5, 0.8))


def test_constant_velocity_poses_continue_a_straight_line_and_an_arc():
    # straight at 1.5 m per frame: the future continues the line
    straight = np.stack([pose(1.5 * t, 0.0) for t in range(8)])
    changed = straight.copy()
    changed[3:] = np.eye(4)  # the future is not read
    out = constant_velocity_poses(changed, observed=3)
    np.testing.assert_allclose(out, straight, atol=1e-12)
    # a left arc: 2 m per frame along a heading that turns 0.1 rad per frame
    arc, heading, xy = [], 0.0, np.zeros(2)
    for _ in range(10):
        arc.append(pose(xy[0], xy[1], heading))
        xy = xy + 2.0 * np.array([math.cos(heading + 0.05), math.sin(heading + 0.05)])
        heading += 0.1
    arc = np.stack(arc)
    np.testing.assert_allclose(constant_velocity_poses(arc, observed=5), arc, atol=1e-9)
    # one observed frame: standing still; a batch: per window
    still = constant_velocity_poses(arc[None, :4], observed=1)
    assert still.shape == (1, 4, 4, 4)
    np.testing.assert_allclose(still[0, 1:], np.repeat(arc[:1], 3, axis=0))
    with pytest.raises(ValueError, match="observed"):
        constant_velocity_poses(arc, observed=11)


def test_constant_velocity_last_frame_uses_no_future_pose():
    spec = GridSpec(size=48, resolution_m=1.0 / 3.0)
    res, observed, length = spec.resolution_m, 5, 12
    poses = np.stack([pose(t * res, t * res, 0.0) for t in range(length)])
    window = static_world_window(list(poses), spec, observed)
    # at constant velocity it is the recorded-pose baseline exactly
    np.testing.assert_allclose(
        constant_velocity_last_frame(window, poses, observed, res),
        ego_compensated_last_frame(window, poses, observed, res),
    )
    # the ego brakes to a stop after the observed frames: the recorded poses know it, the
    # constant-velocity baseline does not (it is the recorded-pose baseline of the
    # extrapolated poses)
    stopped = poses.copy()
    stopped[observed:] = poses[observed - 1]
    extrapolated = constant_velocity_last_frame(window, stopped, observed, res)
    np.testing.assert_allclose(
        extrapolated, ego_compensated_last_frame(window, poses, observed, res)
    )
    assert not np.allclose(extrapolated, ego_compensated_last_frame(window, stopped, observed, res))


def test_is_rejects_bad_class_codes_and_rules():
    from dynocc.metrics.similarity import image_similarity_of_classes

    good = np.array([[0, 1], [2, 2]])
    with pytest.raises(ValueError, match="class codes"):
        image_similarity_of_classes(np.array([[0, 1], [2, 3]]), good)
    with pytest.raises(ValueError, match="class codes"):
        image_similarity_of_classes(good.astype(float), good)
    with pytest.raises(ValueError, match="missing_rule"):
        image_similarity_of_classes(good, good, missing_rule="twice")
    with pytest.raises(ValueError, match="missing_rule"):
        OccupancyPredictionMetrics({"image_similarity": {"missing_rule": "twice"}})
    (similarity,) = [m for m in prediction_metrics() if m.name == "image_similarity"]
    assert similarity.missing_rule == "reference"
