"""Synthetic motion scenes: small seeded worlds of boxes moving at constant velocity, as
predictor windows, for testing whether a predictor can learn motion at all.

A scene is one window of ``T = observed + future`` frames of ``frame_period_s`` on a square
grid of ``size`` cells of ``resolution_m`` (the conventions of :mod:`dynocc.grids`: vehicle
frame x forward, y left, metres; row 0 the front, column 0 the left). It holds

* 1 to 3 **movers**: boxes of car size (4.5 x 2 m) at 1-12 m/s or of pedestrian size
  (0.6 x 0.6 m) at 0.5-2 m/s, any heading, moving along their length axis at constant
  velocity over ground, each inside the view and clear of the ego footprint in every frame
  (warm-up frames included);
* static structure: wall segments (no object, id -1) and parked car-size boxes (labelled
  objects with zero flow), clear of the movers' swept cells;
* the ego at the grid centre, static or driving along x at ``ego_speed_mps``.

Boxes are rasterised by a grid test (a cell belongs to a box when its centre lies in the
closed box). Every cell within ``sensor_range_m`` of the ego origin is observed (no
occlusion): OCCUPIED on a box or wall, FREE elsewhere, EGO on the footprint; beyond the
range it is OCCLUDED (vacuous). The eOGM masses are the project's evidential filter
(:func:`dynocc.grids.evidential.evidential_ogms`, store defaults: observed occupied cells
reach m_O ~0.99, free m_F ~0.99, ego m_O = 1) run from ``warmup`` frames before the
window, or with ``masses="measurement"`` the single-frame measurement masses (occupied
m_O = 0.95, free m_F = 0.95, unseen 0 / 0).

Items (:class:`SyntheticMotionDataset`) have the keys and dtypes of
:class:`dynocc.lit.predictor_data.SequenceDataset` items read with ``motion=True`` and
``reference_frame = observed - 1`` (``mask`` is the ground-truth mask of the movers), so a
compensated :class:`dynocc.lit.predictor.PredictorModule` trains and is scored on them
unchanged. ``flow`` is the backward flow of :mod:`dynocc.grids.motion`: ``-v * dt`` on a
mover's cells (metres, over ground, in the vehicle axes; the ego does not rotate), 0 on
parked boxes, walls and free space; at frame 0 too, as the store's velocity fallback.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import torch
from torch.utils.data import Dataset

from dynocc.grids import EGO_FOOTPRINT_X_M, EGO_FOOTPRINT_Y_M, Cell, GridSpec
from dynocc.grids.evidential import evidential_ogms, measurement_masses
from dynocc.grids.raytrace import ego_footprint_mask
from dynocc.lit.ego_frame import window_in_reference_frame

MASS_MODELS = ("filtered", "measurement")
CAR_SIZE_M = (4.5, 2.0)
PEDESTRIAN_SIZE_M = (0.6, 0.6)
WALL_THICKNESS_M = 0.6


@dataclass(frozen=True)
class SceneParams:
    """Parameters of the synthetic scenes (units in the names; ranges are ``(low, high)``,
    drawn uniformly).

    ``movers``: how many moving boxes (inclusive range); ``pedestrian_probability``: the
    chance that a mover is a pedestrian; ``walls`` / ``parked``: how many wall segments of
    ``wall_length_m`` and parked car-size boxes; ``sensor_range_m``: observed radius around
    the ego origin (None: the whole grid); ``warmup``: frames simulated (and filtered)
    before the window; ``clearance_m``: the gap kept between a mover and the ego footprint
    or anything else; ``masses``: ``"filtered"`` or ``"measurement"`` (module doc).
    """

    size: int = 96
    resolution_m: float = 1.0 / 3.0
    frame_period_s: float = 0.1
    observed: int = 5
    future: int = 10
    movers: tuple[int, int] = (1, 3)
    pedestrian_probability: float = 0.3
    car_speed_mps: tuple[float, float] = (1.0, 12.0)
    pedestrian_speed_mps: tuple[float, float] = (0.5, 2.0)
    walls: tuple[int, int] = (1, 3)
    wall_length_m: tuple[float, float] = (4.0, 12.0)
    parked: tuple[int, int] = (0, 2)
    sensor_range_m: float | None = 20.0
    ego_speed_mps: float = 0.0
    warmup: int = 2
    clearance_m: float = 0.7
    masses: str = "filtered"

    @property
    def window(self) -> int:
        """``T``, frames per window."""
        return self.observed + self.future

    @property
    def spec(self) -> GridSpec:
        return GridSpec(size=self.size, resolution_m=self.resolution_m)


@dataclass(frozen=True)
class MovingBox:
    """A box moving at constant velocity over ground (world = vehicle frame of frame 0 of
    the window, metres): centre ``(x, y)`` at window frame 0, ``size (length, width)``,
    ``heading`` (rad, yaw of the length axis), ``velocity (vx, vy)`` m/s. ``labelled``: an
    object with a track id (movers, parked boxes), not a wall. A box is a mover when its
    velocity is not zero."""

    center: tuple[float, float]
    size: tuple[float, float]
    heading: float
    velocity: tuple[float, float] = (0.0, 0.0)
    labelled: bool = True

    @property
    def moving(self) -> bool:
        return bool(np.any(np.asarray(self.velocity) != 0.0))

    def grown(self, margin_m: float) -> MovingBox:
        """The box with ``margin_m`` more on every side."""
        return replace(self, size=(self.size[0] + 2 * margin_m, self.size[1] + 2 * margin_m))


def box_masks(centers: np.ndarray, size, heading: float, spec: GridSpec) -> np.ndarray:
    """``(N, H, W)`` bool: the cells whose centre lies in the closed box of ``size (length,
    width)`` metres and ``heading`` (rad) centred at each of ``centers (N, 2)`` (vehicle
    frame, metres). The test runs on the cells of the boxes' common bounding rectangle."""
    centers = np.asarray(centers, np.float64).reshape(-1, 2)
    out = np.zeros((len(centers), *spec.shape), bool)
    corners = box_corners(centers, size, heading).reshape(-1, 2)
    row_first, col_first = spec.cell_of(corners[:, 0].max(), corners[:, 1].max())
    row_last, col_last = spec.cell_of(corners[:, 0].min(), corners[:, 1].min())
    rows = slice(max(int(row_first), 0), min(int(row_last) + 1, spec.size))
    cols = slice(max(int(col_first), 0), min(int(col_last) + 1, spec.size))
    if rows.start >= rows.stop or cols.start >= cols.stop:
        return out
    x, y = (axis[rows, cols] for axis in spec.cell_centers())
    dx = x[None] - centers[:, 0, None, None]
    dy = y[None] - centers[:, 1, None, None]
    cos, sin = np.cos(heading), np.sin(heading)
    eps = 1e-9
    inside = np.abs(dx * cos + dy * sin) <= size[0] / 2 + eps
    inside &= np.abs(-dx * sin + dy * cos) <= size[1] / 2 + eps
    out[:, rows, cols] = inside
    return out


def box_corners(centers: np.ndarray, size, heading: float) -> np.ndarray:
    """``(N, 4, 2)`` corners of the box at each of ``centers (N, 2)``, metres."""
    cos, sin = np.cos(heading), np.sin(heading)
    half_l, half_w = size[0] / 2, size[1] / 2
    local = np.array([[half_l, half_w], [half_l, -half_w], [-half_l, -half_w], [-half_l, half_w]])
    rotated = local @ np.array([[cos, sin], [-sin, cos]])
    return np.asarray(centers, np.float64).reshape(-1, 1, 2) + rotated[None]


class SceneBuilder:
    """Draws and rasterises the scenes of one :class:`SceneParams`."""

    def __init__(self, params: SceneParams | None = None):
        self.params = params or SceneParams()
        if self.params.masses not in MASS_MODELS:
            raise ValueError(f"masses must be one of {MASS_MODELS}, got {self.params.masses!r}")
        self.spec = self.params.spec
        self.ego_mask = ego_footprint_mask(self.spec, EGO_FOOTPRINT_X_M, EGO_FOOTPRINT_Y_M)
        x, y = self.spec.cell_centers()
        range_m = self.params.sensor_range_m
        self.seen = np.ones(self.spec.shape, bool) if range_m is None else np.hypot(x, y) <= range_m
        frames = self.params.warmup + self.params.window
        #: times of every simulated frame, s; 0 at window frame 0
        self.times_s = (np.arange(frames) - self.params.warmup) * self.params.frame_period_s
        #: ego position (x, 0) over ground per simulated frame, metres
        self.ego_x_m = self.params.ego_speed_mps * self.times_s

    def vehicle_centers(self, box: MovingBox) -> np.ndarray:
        """``(N, 2)`` the box centre in each simulated frame's vehicle frame, metres."""
        world = np.asarray(box.center) + np.outer(self.times_s, box.velocity)
        return world - np.stack([self.ego_x_m, np.zeros_like(self.ego_x_m)], axis=1)

    def masks(self, box: MovingBox) -> np.ndarray:
        """``(N, H, W)`` bool cells of ``box`` in every simulated frame (a read-only view
        of one frame's for a box that stands still in the vehicle frame)."""
        centers = self.vehicle_centers(box)
        if np.all(centers == centers[0]):
            cells = box_masks(centers[:1], box.size, box.heading, self.spec)
            return np.broadcast_to(cells, (len(centers), *self.spec.shape))
        return box_masks(centers, box.size, box.heading, self.spec)

    def clear(self, box: MovingBox, taken: np.ndarray) -> bool:
        """Whether ``box``, grown by the clearance, misses the ego footprint and ``taken
        (N, H, W)`` in every simulated frame."""
        cells = self.masks(box.grown(self.params.clearance_m))
        return not (cells & (taken | self.ego_mask)).any()

    def fits(self, box: MovingBox, taken: np.ndarray) -> bool:
        """Whether ``box`` stays inside the seen view in every simulated frame and is
        :meth:`clear` of ``taken``."""
        p = self.params
        corners = box_corners(self.vehicle_centers(box), box.size, box.heading)
        if np.abs(corners).max() > self.spec.half_extent_m - p.resolution_m:
            return False
        if p.sensor_range_m is not None and np.hypot(*corners.T).max() > p.sensor_range_m - 0.5:
            return False
        return self.clear(box, taken)

    def draw_boxes(self, seed: int) -> tuple[list[MovingBox], list[MovingBox]]:
        """``(movers, static)`` boxes of scene ``seed`` (module doc): movers first, each
        inside the view and clear of the ego and the earlier ones over the whole window; then
        parked boxes and walls, clear of the ego and of every mover's swept cells (they may
        reach beyond the view)."""
        p, rng = self.params, np.random.default_rng(seed)
        half = self.spec.half_extent_m
        taken = np.zeros((len(self.times_s), *self.spec.shape), bool)
        wanted = int(rng.integers(p.movers[0], p.movers[1] + 1))
        movers: list[MovingBox] = []
        for _ in range(200):
            if len(movers) == wanted:
                break
            pedestrian = rng.random() < p.pedestrian_probability
            size = PEDESTRIAN_SIZE_M if pedestrian else CAR_SIZE_M
            speed = rng.uniform(*(p.pedestrian_speed_mps if pedestrian else p.car_speed_mps))
            heading = rng.uniform(0.0, 2 * np.pi)
            velocity = (speed * np.cos(heading), speed * np.sin(heading))
            # the centre half-way through the frames, where the whole path can fit
            relative = np.abs(np.asarray(velocity) - (p.ego_speed_mps, 0.0))
            extent = relative * (self.times_s[-1] - self.times_s[0]) / 2 + np.abs(
                box_corners(np.zeros(2), size, heading)[0]
            ).max(axis=0)
            span = np.maximum(half - p.resolution_m - extent, 0.0)
            middle = rng.uniform(-span, span)
            start = middle - np.asarray(velocity) * (self.times_s[0] + self.times_s[-1]) / 2
            box = MovingBox(tuple(start), size, heading, velocity)
            if self.fits(box, taken):
                movers.append(box)
                taken |= self.masks(box)
        if len(movers) < p.movers[0]:
            raise RuntimeError(f"scene {seed}: placed {len(movers)} movers of {p.movers[0]}")
        static: list[MovingBox] = []
        counts = {
            "parked": int(rng.integers(p.parked[0], p.parked[1] + 1)),
            "wall": int(rng.integers(p.walls[0], p.walls[1] + 1)),
        }
        for kind, count in counts.items():
            placed = 0
            for _ in range(100):
                if placed == count:
                    break
                parked = kind == "parked"
                size = CAR_SIZE_M if parked else (rng.uniform(*p.wall_length_m), WALL_THICKNESS_M)
                center = tuple(rng.uniform(-half, half, 2))
                box = MovingBox(center, size, rng.uniform(0.0, np.pi), labelled=parked)
                if self.clear(box, taken):
                    static.append(box)
                    taken |= self.masks(box)
                    placed += 1
        return movers, static

    def scene(self, seed: int, boxes: tuple[list[MovingBox], list[MovingBox]] | None = None):
        """The window of scene ``seed`` (or of the given ``(movers, static)`` boxes) as a
        :class:`SyntheticMotionDataset` item (module doc)."""
        p = self.params
        movers, static = self.draw_boxes(seed) if boxes is None else boxes
        frames = len(self.times_s)
        shape = (frames, *self.spec.shape)
        occupied = np.zeros(shape, bool)
        dynamic = np.zeros(shape, bool)
        object_id = np.full(shape, -1, np.int32)
        flow = np.zeros((frames, 2, *self.spec.shape), np.float32)
        for index, box in enumerate([*movers, *static]):
            cells = self.masks(box)
            occupied |= cells
            if box.labelled:
                object_id[cells] = index
            if box.moving:
                dynamic |= cells
                for axis in range(2):
                    flow[:, axis][cells] = -box.velocity[axis] * p.frame_period_s
        sgm = np.full(shape, int(Cell.OCCLUDED), np.uint8)
        sgm[:, self.seen] = int(Cell.FREE)
        sgm[occupied & self.seen] = int(Cell.OCCUPIED)
        sgm[:, self.ego_mask] = int(Cell.EGO)
        poses = np.tile(np.eye(4), (frames, 1, 1))
        poses[:, 0, 3] = self.ego_x_m
        if p.masses == "filtered":
            masses = evidential_ogms(sgm, poses, self.spec)
        else:
            masses = np.stack([measurement_masses(frame) for frame in sgm])
        window = slice(p.warmup, None)
        true_mask = torch.from_numpy(dynamic[window, None].astype(np.float32))
        item = {
            "masses": torch.from_numpy(np.ascontiguousarray(masses[window], np.float32)),
            "mask": true_mask.clone(),
            "true_mask": true_mask,
            "poses": torch.from_numpy(np.ascontiguousarray(poses[window])),
            "sgm": torch.from_numpy(np.ascontiguousarray(sgm[window])),
            "flow": torch.from_numpy(np.ascontiguousarray(flow[window])),
            "object_id": torch.from_numpy(np.ascontiguousarray(object_id[window])),
        }
        item.update(self.fixed_tensors(item))
        item.update(segment=f"synthetic_{seed}", start=0, motion_labels=torch.tensor(True))
        return item

    def fixed_tensors(self, item: dict, exact: bool = False) -> dict:
        """The ``fixed_*`` tensors of a window ``item`` in the vehicle frame of frame
        ``observed - 1`` (:func:`dynocc.lit.ego_frame.window_in_reference_frame`, as the
        dataset computes them). For a static ego, unless ``exact``, without the warps: the
        window itself, every frame's footprint the ego mask and every other cell covered
        (what the warps give up to float error, and much faster)."""
        if exact or self.params.ego_speed_mps != 0.0:
            fixed = window_in_reference_frame(
                item["masses"][None],
                {"mask": item["mask"][None], "true_mask": item["true_mask"][None]},
                item["poses"][None],
                self.params.observed - 1,
                self.params.resolution_m,
                torch.from_numpy(self.ego_mask),
            )
            return {f"fixed_{key}": value[0] for key, value in fixed.items()}
        frames = item["masses"].shape[0]
        footprint = torch.from_numpy(self.ego_mask).expand(frames, 1, *self.spec.shape)
        return {
            "fixed_masses": item["masses"].clone(),
            "fixed_mask": item["mask"].clone(),
            "fixed_true_mask": item["true_mask"].clone(),
            "fixed_footprint": footprint.clone(),
            "fixed_valid": ~footprint,
        }


class SyntheticMotionDataset(Dataset):
    """Scenes ``seed, seed + 1, ..`` (``count`` of them) of one :class:`SceneParams` as a
    torch Dataset of :class:`dynocc.lit.predictor_data.SequenceDataset`-like items (module
    doc); item ``i`` is scene ``seed + i``, the same tensors on every call."""

    def __init__(self, count: int, seed: int = 0, params: SceneParams | None = None):
        if count < 1:
            raise ValueError(f"count must be >= 1, got {count}")
        self.count, self.seed = int(count), int(seed)
        self.builder = SceneBuilder(params)

    @property
    def params(self) -> SceneParams:
        return self.builder.params

    def __len__(self) -> int:
        return self.count

    def __getitem__(self, index: int) -> dict:
        if not 0 <= index < self.count:
            raise IndexError(index)
        return self.builder.scene(self.seed + int(index))


__all__ = [
    "CAR_SIZE_M",
    "MASS_MODELS",
    "PEDESTRIAN_SIZE_M",
    "MovingBox",
    "SceneBuilder",
    "SceneParams",
    "SyntheticMotionDataset",
    "box_corners",
    "box_masks",
]
