"""Actors as the labels and the LiDAR see them: label boxes and solid shapes.

World frame, metres, radians.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class ActorBoxes:
    """Label boxes of a set of actors, world frame (all arrays have ``N`` rows).

    center ``(N, 3)`` box centre (bottom on the terrain), size ``(N, 3)`` length/width/
    height, heading ``(N,)``, velocity ``(N, 3)`` of the box centre (m/s), plus per actor
    kind (``"car"``, ``"van"``, ``"truck"``, ``"bus"``, ``"cyclist"``, ``"pedestrian"``),
    class_id, track_id, rear_overhang and wheelbase (vehicles; 0 for pedestrians).
    """

    kind: list[str]
    class_id: np.ndarray
    track_id: np.ndarray
    center: np.ndarray
    size: np.ndarray
    heading: np.ndarray
    velocity: np.ndarray
    rear_overhang: np.ndarray
    wheelbase: np.ndarray


def actor_primitives(boxes: ActorBoxes, first_object: int):
    """Solid shapes for actor boxes; ``object`` indices start at ``first_object``.

    Returns lists ``(box_center, box_size, box_yaw, box_object, cyl_xy, cyl_radius, cyl_z,
    cyl_object, sph_center, sph_radius, sph_object)`` of numpy arrays to concatenate.
    Vehicles: lower body, cabin or cargo box and two axle blocks (so rays pass between
    the body and the ground only between the wheels); cyclists: frame, rider and head;
    pedestrians: a body cylinder and a head sphere.
    """
    out = [[] for _ in range(11)]
    if len(boxes.kind) == 0:
        return out
    kinds = np.array(boxes.kind)
    ground = boxes.center[:, 2] - 0.5 * boxes.size[:, 2]
    obj_all = first_object + np.arange(len(kinds), dtype=np.int32)

    def add_boxes(idx, x_off, length, width, z0, z1):
        yaw = boxes.heading[idx]
        c = boxes.center[idx]
        cx = c[:, 0] + x_off * np.cos(yaw)
        cy = c[:, 1] + x_off * np.sin(yaw)
        g = ground[idx]
        out[0].append(np.stack([cx, cy, g + 0.5 * (z0 + z1)], axis=1))
        out[1].append(
            np.stack(
                [np.broadcast_to(length, cx.shape), np.broadcast_to(width, cx.shape), z1 - z0],
                axis=1,
            )
        )
        out[2].append(yaw)
        out[3].append(obj_all[idx])

    for kind in ("car", "van", "truck", "bus"):
        idx = np.nonzero(kinds == kind)[0]
        if len(idx) == 0:
            continue
        L, W, H = boxes.size[idx, 0], boxes.size[idx, 1], boxes.size[idx, 2]
        ro, wb = boxes.rear_overhang[idx], boxes.wheelbase[idx]
        clearance = np.minimum(0.11 * H, 0.35)
        if kind == "car":
            add_boxes(idx, 0.0, L, W, clearance, 0.56 * H)
            add_boxes(idx, -0.06 * L, 0.5 * L, W - 0.12, 0.56 * H, H)
        elif kind == "truck":
            add_boxes(idx, 0.5 * L - 1.1, np.full_like(L, 2.2), W, clearance + 0.1, 0.85 * H)
            add_boxes(idx, -0.5 * L + 0.5 * (L - 2.5), L - 2.5, W, 0.3 * H, H)
        else:
            add_boxes(idx, 0.0, L, W, clearance, H)
        rear_axle = -0.5 * L + ro
        for axle in (rear_axle, rear_axle + wb):
            add_boxes(
                idx, axle, np.full_like(L, 0.62), W - 0.06, np.zeros_like(L), clearance + 0.12
            )

    idx = np.nonzero(kinds == "cyclist")[0]
    if len(idx):
        L, W, H = boxes.size[idx, 0], boxes.size[idx, 1], boxes.size[idx, 2]
        add_boxes(idx, np.zeros_like(L), L, np.full_like(L, 0.12), np.full_like(L, 0.05), 0.55 * H)
        add_boxes(idx, -0.08 * L, np.full_like(L, 0.45), W, 0.5 * H, 0.86 * H)
        yaw = boxes.heading[idx]
        hx = boxes.center[idx, 0] - 0.02 * L * np.cos(yaw)
        hy = boxes.center[idx, 1] - 0.02 * L * np.sin(yaw)
        out[8].append(np.stack([hx, hy, ground[idx] + H - 0.12], axis=1))
        out[9].append(np.full(len(idx), 0.12))
        out[10].append(obj_all[idx])

    idx = np.nonzero(kinds == "pedestrian")[0]
    if len(idx):
        W, H = boxes.size[idx, 1], boxes.size[idx, 2]
        g = ground[idx]
        out[4].append(boxes.center[idx, :2])
        out[5].append(0.42 * W)
        out[6].append(np.stack([g - 0.05, g + H - 0.22], axis=1))
        out[7].append(obj_all[idx])
        out[8].append(np.stack([boxes.center[idx, 0], boxes.center[idx, 1], g + H - 0.11], axis=1))
        out[9].append(np.full(len(idx), 0.11))
        out[10].append(obj_all[idx])
    return out
