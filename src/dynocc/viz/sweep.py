"""A LiDAR sweep as a perspective view and a grid-less top view (vehicle frame).

Command line (renders the README figure from the default configuration)::

    python -m dynocc.viz.sweep --out docs/images/sim_sweep.png [--segment 0 --frame 10]
    python -m dynocc.viz.sweep --archive data/sim/segments/sim_s0_000.npz --frame 10 --out x.png
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Polygon  # noqa: E402

from dynocc.data.frame import Frame, ObjectClass  # noqa: E402

GROUND_COLOUR = "#9e9e9e"
STATIC_COLOUR = "#1f77b4"
MOVING_COLOUR = "#d62728"
CLASS_COLOURS = {
    ObjectClass.VEHICLE: "#ff7f0e",
    ObjectClass.PEDESTRIAN: "#2ca02c",
    ObjectClass.CYCLIST: "#9467bd",
    ObjectClass.SIGN: "#8c564b",
    ObjectClass.UNKNOWN: "#7f7f7f",
}


def point_colours(frame: Frame) -> np.ndarray:
    """One colour per point: ground grey, moving red, other objects by height (viridis)."""
    colours = plt.cm.viridis(np.clip(frame.points[:, 2] / 4.0, 0, 1))
    if frame.ground is not None:
        colours[frame.ground] = matplotlib.colors.to_rgba(GROUND_COLOUR)
    if frame.moving is not None:
        colours[frame.moving] = matplotlib.colors.to_rgba(MOVING_COLOUR)
    return colours


def box_corners_xy(center: np.ndarray, size: np.ndarray, heading: float) -> np.ndarray:
    """``(4, 2)`` footprint corners of a box, counter-clockwise, vehicle frame."""
    half_l, half_w = size[0] / 2, size[1] / 2
    local = np.array([[half_l, half_w], [-half_l, half_w], [-half_l, -half_w], [half_l, -half_w]])
    c, s = np.cos(heading), np.sin(heading)
    return local @ np.array([[c, s], [-s, c]]) + center[:2]


def render_sweep_figure(
    frame: Frame, title: str = "", top_view_half_extent_m: float = 40.0, max_points: int = 60000
):
    """Two panels: a perspective view of the sweep and a top view with the labelled boxes.

    Top view axes: horizontal = -y (left of the vehicle is left), vertical = x (ahead is up).
    """
    rng = np.random.default_rng(0)
    keep = np.arange(frame.num_points)
    if frame.num_points > max_points:
        keep = np.sort(rng.choice(frame.num_points, max_points, replace=False))
    points = frame.points[keep]
    colours = point_colours(frame)[keep]

    figure = plt.figure(figsize=(16, 7.5))
    grid = figure.add_gridspec(1, 2, width_ratios=(1.25, 1.0))
    view = figure.add_subplot(grid[0, 0], projection="3d")
    near = np.linalg.norm(points[:, :2], axis=1) < 30.0
    view.scatter(
        -points[near, 1], points[near, 0], points[near, 2], c=colours[near], s=0.5, linewidths=0
    )
    view.set_xlim(-30, 30)
    view.set_ylim(-30, 30)
    view.set_zlim(-2, 6)
    view.set_box_aspect((1, 1, 0.14), zoom=1.45)
    view.view_init(elev=24, azim=-112)
    view.set_axis_off()
    view.set_title("sweep (perspective, vehicle frame)")

    top = figure.add_subplot(grid[0, 1])
    top.scatter(-points[:, 1], points[:, 0], c=colours, s=0.4, linewidths=0)
    for center, size, heading, class_id, velocity in zip(
        frame.boxes.center,
        frame.boxes.size,
        frame.boxes.heading,
        frame.boxes.class_id,
        frame.boxes.velocity,
    ):
        corners = box_corners_xy(center, size, heading)
        moving = np.linalg.norm(velocity[:2]) > 0.5
        top.add_patch(
            Polygon(
                np.stack([-corners[:, 1], corners[:, 0]], axis=1),
                closed=True,
                fill=False,
                lw=1.2 if moving else 0.7,
                ls="-" if moving else "--",
                edgecolor=CLASS_COLOURS.get(ObjectClass(int(class_id)), "k"),
            )
        )
    ego = box_corners_xy(np.zeros(3), np.array([5.171, 2.0]), 0.0) + np.array([1.7855, 0.0])
    top.add_patch(Polygon(np.stack([-ego[:, 1], ego[:, 0]], axis=1), closed=True, color="#8b0000"))
    top.set_xlim(-top_view_half_extent_m, top_view_half_extent_m)
    top.set_ylim(-top_view_half_extent_m, top_view_half_extent_m)
    top.set_aspect("equal")
    top.set_xlabel("-y (m, left of the ego vehicle is left)")
    top.set_ylabel("x (m, ahead is up)")
    top.set_title("top view: ground grey, moving red, boxes solid = moving, dashed = static")
    if title:
        figure.suptitle(title)
    figure.tight_layout()
    return figure


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--out", type=Path, required=True, help="PNG to write")
    parser.add_argument(
        "--archive", type=Path, help="frame archive to read; default: simulate from conf/"
    )
    parser.add_argument("--segment", type=int, default=0, help="segment index when simulating")
    parser.add_argument("--frame", type=int, default=10)
    parser.add_argument("overrides", nargs="*", help="Hydra overrides of conf/ when simulating")
    args = parser.parse_args(argv)

    from dynocc import io

    if args.archive:
        from dynocc.data.archive import read_segment

        segment = read_segment(args.archive)
    else:
        from omegaconf import OmegaConf

        from dynocc.config import validate_config
        from dynocc.config.compose import compose_conf
        from dynocc.data.sim.source import simulate_segment

        cfg = validate_config(compose_conf(args.overrides))
        sim_cfg = OmegaConf.to_object(cfg.data.sim)
        sim_cfg.frames_per_segment = args.frame + 1
        segment = simulate_segment(sim_cfg, cfg.seed, args.segment)
    frame = segment.frame(args.frame)
    figure = render_sweep_figure(
        frame, title=f"{segment.name}, frame {min(args.frame, segment.num_frames - 1)}"
    )
    io.save_figure(args.out, figure)
    print(f"wrote {args.out} ({frame.num_points} points, {len(frame.boxes)} boxes)")


if __name__ == "__main__":
    main()
