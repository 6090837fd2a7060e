"""Ground scores by surface and the world statistics, on hand-built frames with known counts."""

from __future__ import annotations

import numpy as np
import pytest

from dynocc import world_statistics
from dynocc.data.frame import Boxes, ObjectClass, Surface
from dynocc.grids import Cell
from dynocc.grids.ground.scoring import precision_recall_by_surface, surface_confusion

ROAD, WALK, TERRAIN, NONE = Surface.ROAD, Surface.SIDEWALK, Surface.TERRAIN, Surface.NONE


def test_surface_confusion_on_a_hand_built_frame():
    """1 m cells over |x|, |y| < 2 (4 x 4). Cell (row 0, col 0) holds x, y in (1, 2]."""
    rows = [
        # (x, y, surface, predicted ground)
        # a road cell: 3 road returns, one missed; a car's sill called ground -> road FP
        (1.5, 1.5, ROAD, True),
        (1.4, 1.6, ROAD, True),
        (1.6, 1.4, ROAD, False),
        (1.5, 1.5, NONE, True),
        # a sidewalk cell with one terrain return: a wall base called ground -> sidewalk FP
        (-1.5, 1.5, WALK, True),
        (-1.4, 1.5, WALK, True),
        (-1.5, 1.4, TERRAIN, True),
        (-1.5, 1.6, NONE, True),
        (-1.5, 1.7, NONE, False),  # a true negative
        # a terrain cell, all missed
        (0.5, -1.5, TERRAIN, False),
        (0.6, -1.5, TERRAIN, False),
        # no ground in this cell: its false positive is charged to no surface
        (-0.5, -0.5, NONE, True),
        # outside the scored square: ignored
        (2.5, 0.0, ROAD, False),
        (0.0, -2.5, NONE, True),
    ]
    points = np.array([[x, y, 0.0] for x, y, _, _ in rows], np.float32)
    surface = np.array([s for _, _, s, _ in rows], np.int8)
    predicted = np.array([p for *_, p in rows])
    counts = surface_confusion(points, predicted, surface, half_extent_m=2.0, cell_m=1.0)
    expected = np.zeros((len(Surface), 3), np.int64)
    expected[ROAD] = (2, 1, 1)
    expected[WALK] = (2, 1, 0)
    expected[TERRAIN] = (1, 0, 2)
    expected[NONE] = (0, 1, 0)
    np.testing.assert_array_equal(counts, expected)
    # Overall counts are the plain ones over the square.
    inside = (np.abs(points[:, 0]) < 2) & (np.abs(points[:, 1]) < 2)
    truth = surface != NONE
    assert counts[:, 0].sum() == np.sum(predicted & truth & inside)
    assert counts[:, 1].sum() == np.sum(predicted & ~truth & inside)
    assert counts[:, 2].sum() == np.sum(~predicted & truth & inside)

    scores = precision_recall_by_surface(counts + counts)  # summing frames keeps ratios
    # rounded to 5 digits
    assert scores["road"] == pytest.approx(
        {"precision": 2 / 3, "recall": 2 / 3, "returns": 6}, abs=1e-5
    )
    assert scores["sidewalk_and_curb"] == pytest.approx(
        {"precision": 2 / 3, "recall": 1.0, "returns": 4}, abs=1e-5
    )
    assert scores["terrain"] == pytest.approx(
        {"precision": 1.0, "recall": 1 / 3, "returns": 6}, abs=1e-5
    )
    assert scores["unattributed_false_positives"] == 2


def test_scores_of_an_empty_surface_are_none():
    counts = np.zeros((len(Surface), 3), np.int64)
    counts[ROAD] = (5, 0, 0)
    scores = precision_recall_by_surface(counts)
    assert scores["road"] == {"precision": 1.0, "recall": 1.0, "returns": 5}
    assert scores["terrain"] == {"precision": None, "recall": None, "returns": 0}


def boxes(rows) -> Boxes:
    """Boxes from rows ``(x, y, class, vx, vy)``."""
    rows = np.asarray(rows, np.float64).reshape(-1, 5)
    m = len(rows)
    return Boxes(
        center=np.column_stack([rows[:, :2], np.ones(m)]),
        size=np.tile([4.0, 2.0, 1.5], (m, 1)),
        heading=np.zeros(m),
        class_id=rows[:, 2].astype(np.int8),
        track_id=np.arange(m, dtype=np.int64),
        velocity=np.column_stack([rows[:, 3:5], np.zeros(m)]),
    )


def test_world_statistics_of_hand_built_frames():
    vehicle, pedestrian, cyclist = ObjectClass.VEHICLE, ObjectClass.PEDESTRIAN, ObjectClass.CYCLIST
    counts = world_statistics.empty_counts()
    sgm = np.full((10, 10), Cell.FREE, np.uint8)
    sgm[0, :4] = Cell.OCCUPIED  # 4 occupied
    sgm[5:, :] = Cell.OCCLUDED  # 50 occluded
    sgm[4, 4] = Cell.EGO
    mask = np.zeros((10, 10), bool)
    mask[0, :2] = True  # 2 dynamic
    world_statistics.add_frame(
        counts,
        1000,
        sgm,
        mask,
        boxes(
            [
                (10.0, 0.0, vehicle, 8.0, 6.0),  # 10 m away, 10 m/s: bin [10, 12.5)
                (0.0, -19.9, pedestrian, 1.2, 0.0),  # 19.9 m, bin [1, 2)
                (30.0, 30.0, vehicle, 0.0, 0.0),  # 42.4 m: beyond both ranges
                (-25.0, 0.0, cyclist, np.nan, np.nan),  # 25 m, speed unknown
                (0.0, 39.0, vehicle, 25.0, 0.0),  # 39 m, bin [20, inf)
            ]
        ),
    )
    sgm2 = np.full((10, 10), Cell.FREE, np.uint8)
    sgm2[1, :8] = Cell.OCCUPIED  # 8 occupied
    sgm2[4, 4] = Cell.EGO
    world_statistics.add_frame(counts, 3000, sgm2, np.zeros((10, 10), bool), Boxes.empty())
    assert counts["points"] == [1000, 3000]
    assert counts["occupied_cells"] == [4, 8] and counts["dynamic_cells"] == [2, 0]

    cells = {c.name.lower(): int(np.sum(sgm == c) + np.sum(sgm2 == c)) for c in Cell}
    summary = world_statistics.summarise([counts, world_statistics.empty_counts()], cells)
    assert summary["frames"] == 2
    assert summary["cell_share"] == {
        "occluded": 0.25,
        "free": pytest.approx((45 + 91) / 200),
        "occupied": 0.06,
        "ego": 0.01,
        "dynamic": 0.01,
    }
    assert summary["points_per_sweep"] == {
        "mean": 2000.0,
        "min": 1000,
        "median": 2000.0,
        "max": 3000,
    }
    within = summary["objects_within_m"]
    assert within["20"] == {
        "unknown": 0,
        "vehicle": 0.5,
        "pedestrian": 0.5,
        "sign": 0,
        "cyclist": 0,
    }
    assert within["40"] == {
        "unknown": 0,
        "vehicle": 1.0,
        "pedestrian": 0.5,
        "sign": 0,
        "cyclist": 0.5,
    }
    histogram = summary["object_speed_histogram"]
    edges = histogram["edges_mps"]
    assert histogram["range_m"] == 40.0 and edges[0] == 0.0
    expected_vehicle = [0] * len(edges)
    expected_vehicle[edges.index(10.0)] = 1
    expected_vehicle[-1] = 1
    assert histogram["counts"]["vehicle"] == expected_vehicle
    assert histogram["counts"]["pedestrian"][edges.index(1.0)] == 1
    assert sum(histogram["counts"]["pedestrian"]) == 1
    assert sum(histogram["counts"]["cyclist"]) == 0 and histogram["unknown_speed"]["cyclist"] == 1

    shares = world_statistics.per_frame_shares([counts])
    np.testing.assert_allclose(shares["occupied"], [0.04, 0.08])
    np.testing.assert_allclose(shares["dynamic"], [0.02, 0.0])


def test_world_statistics_figure(tmp_path):
    counts = world_statistics.empty_counts()
    rng = np.random.default_rng(0)
    for _ in range(5):
        sgm = rng.choice([Cell.FREE, Cell.OCCUPIED, Cell.OCCLUDED], size=(16, 16)).astype(np.uint8)
        world_statistics.add_frame(
            counts, 50_000, sgm, rng.random((16, 16)) < 0.01, boxes([(5.0, 5.0, 1, 3.0, 0.0)])
        )
    cells = {c.name.lower(): int(n) for c, n in zip(Cell, [400, 400, 480, 0], strict=True)}
    summary = world_statistics.summarise([counts], cells)
    out = tmp_path / "world_statistics.png"
    world_statistics.write_figure(summary, [counts], out, "sim")
    assert out.stat().st_size > 10_000
