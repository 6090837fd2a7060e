"""Where a trained motion predictor loses its moving soft-IoU: its velocity, its other trained
parts, or the masks it moves, on ``evaluate``'s test windows.

For each trained ``double_prong_flow`` predictor of a finished pipeline (run it from the
repository root after ``make demo``), the test windows are scored as ``evaluate`` scores
them (constant-velocity future poses) five times, parts of the move swapped:

* ``model``: the predictor as trained (its row of ``reports/results.md``);
* ``model_unrefined``: the predictor with its refinement reset to zero (the moved layer as
  the splat leaves it; the trained parts were trained with the refinement);
* ``model_true_velocity``: its trained parts, but every cell moved at the true velocity of
  frame ``k - 1`` (the store's flow, averaged over each track as the family averages it);
* ``prior_untrained``: the motion network at its initial weights and full trust in its
  velocity prior (``v = P``: the tracker's objects moved at the registered velocity, no
  refinement); the static prong's trained head kept;
* ``true_velocity_untrained``: the same network moved at the true velocity: the bound of
  moving the masked last frame, with these masks, without a refinement.

Each prints one JSON line with the moving soft-IoU at 1.0 s, the moving MSE, the flow EPE,
the grid MSE and Image Similarity, and per-track velocity errors: every track of the grown
mask at ``k - 1`` is matched to the labelled object holding most of its cells, and the
velocity of the move (``velocity``) and the prior (``prior``) are compared with the object's
mean velocity over the first second ahead (its cells' centroid at ``k + 9`` against ``k -
1``, both in frame ``k - 1``'s axes; objects that touch the grid's edge are left out), in
m/s: mean and median error on the tracks whose object moves (over
:data:`MOVING_FROM_MPS`), and the median ratio of the speeds. A line ``masks`` per predictor
gives how much of the moving objects of frame ``k - 1`` the grown mask covers. The
``model`` line says whether its moving soft-IoU is the one ``metrics/eval.json`` holds
(``same_as_eval_json``: the scoring is ``evaluate``'s).

    python benchmarks/motion_bounds.py [override ...] [--predictors double_prong_flow_ego ...]

Overrides are Hydra overrides of the composed configuration, e.g.
``evaluate.checkpoint_root=/elsewhere/models/predictor`` for checkpoints trained elsewhere.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

import numpy as np  # noqa: E402
import torch  # noqa: E402
from omegaconf import OmegaConf  # noqa: E402

from dynocc.config.compose import compose_conf  # noqa: E402
from dynocc.grids.warp import relative_se2  # noqa: E402
from dynocc.lit.precision import EVALUATION_PRECISION  # noqa: E402
from dynocc.metrics.occupancy import FRAME_PERIOD_S  # noqa: E402
from dynocc.models.double_prong_flow import object_mean  # noqa: E402
from dynocc.stages import make_trainer  # noqa: E402
from dynocc.stages.evaluate import _datamodule, _load_model, _summary_row  # noqa: E402

VARIANTS = (
    "model",
    "model_unrefined",
    "model_true_velocity",
    "prior_untrained",
    "true_velocity_untrained",
)
#: Mean speed over the first second ahead from which a labelled object counts as moving.
MOVING_FROM_MPS = 0.5
#: Frames ahead of ``k - 1`` whose centroid gives an object's mean velocity (1.0 s).
AHEAD = round(1.0 / FRAME_PERIOD_S)
METRICS = ("moving_soft_iou_1s", "moving_mse", "flow_epe", "mse", "image_similarity")


def true_velocity(flow: torch.Tensor, objects: torch.Tensor | None, rigid: bool, res: float):
    """``(B, 2, H, W)`` true velocity of frame ``k - 1`` in cells per frame from its backward
    ``flow (B, 2, H, W)`` (metres, NaN unknown: 0), averaged over each track when ``rigid``."""
    velocity = -torch.nan_to_num(flow.float(), nan=0.0) / res
    return object_mean(velocity, objects) if rigid and objects is not None else velocity


def object_centroid(object_id, poses, frame, reference, number, res) -> np.ndarray | None:
    """Centroid ``(x, y)`` (metres, frame ``reference``'s vehicle frame) of the cells of
    object ``number`` in ``frame``; None where it has none or touches the grid's edge."""
    rows, cols = np.nonzero(object_id[frame] == number)
    size = object_id.shape[-1]
    if (
        rows.size == 0
        or min(rows.min(), cols.min()) == 0
        or max(rows.max(), cols.max()) == size - 1
    ):
        return None
    half = size * res / 2.0
    x, y = half - (rows.mean() + 0.5) * res, half - (cols.mean() + 0.5) * res
    return (relative_se2(poses[frame], poses[reference]) @ np.array([x, y, 1.0]))[:2]


def track_records(batch: dict, state: dict, observed: int, res: float) -> tuple[list, list]:
    """Per track: the matched object's mean velocity to 1 s, the move's and the prior's (m/s,
    vehicle axes); per moving object of frame ``k - 1``: its cells and their coverage."""
    k = observed
    objects = state["objects"].cpu().numpy()
    velocity, prior = state["velocity"].detach().cpu().numpy(), state["prior"].cpu().numpy()
    object_id = batch["object_id"].cpu().numpy()
    poses = batch["poses"].cpu().numpy().astype(np.float64)
    moving = batch["true_mask"][:, k - 1, 0].cpu().numpy() > 0.5
    masked = state["mask"][:, k - 1, 0].cpu().numpy() > 0.5
    to_mps = res / FRAME_PERIOD_S
    tracks, coverage = [], []
    for b in range(objects.shape[0]):
        for number in np.unique(object_id[b, k - 1][moving[b] & (object_id[b, k - 1] >= 0)]):
            cells = (object_id[b, k - 1] == number) & moving[b]
            coverage.append(
                (int(cells.sum()), float(masked[b][cells].mean()), bool(objects[b][cells].any()))
            )
        for track in range(1, int(objects[b].max()) + 1):
            cells = objects[b] == track
            ids = object_id[b, k - 1][cells]
            ids = ids[ids >= 0]
            if ids.size == 0:
                continue
            number = np.bincount(ids).argmax()
            start = object_centroid(object_id[b], poses[b], k - 1, k - 1, number, res)
            end = object_centroid(object_id[b], poses[b], k - 1 + AHEAD, k - 1, number, res)
            if start is None or end is None:
                continue
            tracks.append(
                {
                    "truth": (end - start) / (AHEAD * FRAME_PERIOD_S),
                    "velocity": velocity[b][:, cells].mean(axis=1) * to_mps,
                    "prior": prior[b][:, cells].mean(axis=1) * to_mps,
                }
            )
    return tracks, coverage


def instrument(module, variant: str, tracks: list, coverage: list) -> None:
    """Swap the move's velocity of ``module`` for ``variant`` and record each test batch's
    tracks (instance attributes: the class is untouched)."""
    family, network = module.family, module.model
    observed, res = int(module.hparams.observed), float(module.hparams.resolution_m)
    if variant == "model_unrefined":
        with torch.no_grad():
            for parameter in (*network.refine_offsets.parameters(), network.refine_moved):
                parameter.zero_()
    if variant.endswith("untrained"):
        kwargs = OmegaConf.to_container(OmegaConf.create(dict(module.hparams.network_kwargs)))
        network.load_state_dict(family.build_network(**kwargs).state_dict())
        with torch.no_grad():
            network.prior_gate.bias.fill_(1.0)  # full trust: v = P
    state: dict = {}
    motion, prongs = network.motion, family.prongs

    def swapped_motion(masses, mask, k, prior=None, objects=None):
        features, velocity = motion(masses, mask, k, prior, objects)
        if "true_velocity" in variant:
            velocity = true_velocity(state["flow"], objects, network.rigid_objects, res)
        state.update(objects=objects, velocity=velocity, prior=prior)
        return features, velocity

    def recorded_prongs(lit_module, batch, steps):
        state["flow"] = batch["flow"][:, observed - 1].to(batch["masses"].device)
        out = prongs(lit_module, batch, steps)
        if steps > AHEAD and state.get("objects") is not None:
            state["mask"] = out["mask"]
            found, covered = track_records(batch, state, observed, res)
            tracks.extend(found)
            coverage.extend(covered)
        return out

    network.motion = swapped_motion
    family.prongs = recorded_prongs


def velocity_errors(tracks: list) -> dict:
    moving = [t for t in tracks if np.linalg.norm(t["truth"]) > MOVING_FROM_MPS]
    row: dict = {"tracks": len(tracks), "moving_tracks": len(moving)}
    if not moving:
        return row
    speed = np.array([np.linalg.norm(t["truth"]) for t in moving])
    for key in ("velocity", "prior"):
        error = np.array([np.linalg.norm(t[key] - t["truth"]) for t in moving])
        ratio = np.array([np.linalg.norm(t[key]) for t in moving]) / speed
        row[f"{key}_error_mps_mean"] = round(float(error.mean()), 3)
        row[f"{key}_error_mps_median"] = round(float(np.median(error)), 3)
        row[f"{key}_speed_ratio_median"] = round(float(np.median(ratio)), 3)
    row["true_speed_mps_median"] = round(float(np.median(speed)), 3)
    return row


def measure(cfg, name: str) -> list[dict]:
    metric_options = OmegaConf.to_container(cfg.evaluate.metrics, resolve=True)
    evaluated = Path(cfg.paths.metrics) / "eval.json"
    lines = []
    for variant in VARIANTS:
        module, mask_source = _load_model(cfg, name)
        if module.hparams.family_name != "double_prong_flow":
            raise SystemExit(f"{name} is a {module.hparams.family_name} predictor, not a flow one")
        tracks, coverage = [], []
        instrument(module, variant, tracks, coverage)
        module.future_pose_source = "constant_velocity"
        module.use_metrics(metric_options)
        module.score_training_loss = False
        trainer = make_trainer(
            cfg, 1, False, [], enable_progress_bar=False, precision=EVALUATION_PRECISION
        )
        trainer.test(module, datamodule=_datamodule(cfg, mask_source), verbose=False)
        row = _summary_row(module, 0, 0.0)
        line = {"predictor": name, "variant": variant, "test_windows": row["test_windows"]}
        line.update({metric: row.get(metric) for metric in METRICS})
        line["moving_soft_iou_1s_se"] = row.get("moving_soft_iou_1s_se")
        if variant == "model":  # a check: the row evaluate wrote for this predictor
            written = json.loads(evaluated.read_text()).get(name, {}) if evaluated.exists() else {}
            if "moving_soft_iou_1s" in written:
                line["same_as_eval_json"] = bool(
                    abs(written["moving_soft_iou_1s"] - row["moving_soft_iou_1s"]) < 1e-6
                )
        lines.append({**line, **velocity_errors(tracks)})
        if variant == "model":
            cells = sum(n for n, _, _ in coverage)
            lines.append(
                {
                    "predictor": name,
                    "masks": mask_source,
                    "moving_objects": len(coverage),
                    "with_a_masked_cell": sum(share > 0 for _, share, _ in coverage),
                    "tracked": sum(tracked for _, _, tracked in coverage),
                    "moving_cells": cells,
                    "moving_cells_masked": round(
                        sum(n * share for n, share, _ in coverage) / max(cells, 1), 3
                    ),
                }
            )
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        "--predictors", nargs="+", default=None, help="default: every trained flow predictor"
    )
    parser.add_argument("overrides", nargs="*", help="Hydra overrides, key=value")
    args = parser.parse_args()
    torch.set_num_threads(2)
    logging.disable(logging.WARNING)
    cfg = compose_conf(list(args.overrides))
    root = Path(cfg.evaluate.checkpoint_root)
    flow_entries = [n for n, e in cfg.predictors.items() if e.family == "double_prong_flow"]
    for name in args.predictors or [n for n in flow_entries if (root / n / "mode2.ckpt").exists()]:
        for line in measure(cfg, name):
            print(json.dumps(line), flush=True)


if __name__ == "__main__":
    main()
