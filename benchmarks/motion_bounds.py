"""Where a trained motion predictor loses its moving soft-IoU: its velocity, its other trained
parts, or the masks it moves, on ``evaluate``'s test windows.

For each trained ``double_prong_flow`` predictor of a finished pipeline (run it from the
repository root after ``make demo``), the test windows are scored as ``evaluate`` scores
them (constant-velocity future poses) once per variant (all five by default), parts of
the move swapped:

* ``model``: the predictor as trained (its row of ``reports/results.md``);
* ``model_unrefined``: the predictor with its refinement reset to zero (the moved layer as
  the splat leaves it; the trained parts were trained with the refinement);
* ``model_true_velocity``: its trained parts, but every cell moved at its true velocity of
  frame ``k - 1`` (the store's flow, per cell, not averaged over the tracks; windows
  without motion labels keep the model's velocity);
* ``prior_untrained``: the motion network at its initial weights and full trust in its
  velocity prior (``v = P``: the tracker's objects moved at the registered velocity, no
  refinement); the static prong's trained head kept;
* ``true_velocity_untrained``: the same network moved at the true velocity: what moving
  the masked last frame scores with these masks, without a refinement, when every cell
  moves as its object did at ``k - 1`` (the objects' later turns and speed changes are not
  in it).

Each prints one JSON line with the moving soft-IoU at 1.0 s, the moving MSE, the flow EPE,
the grid MSE and Image Similarity, and per-track velocity errors: every track of the grown
mask at ``k - 1`` of each window is matched to the labelled object holding most of its
cells (an object the tracker split counts once per part; one in several windows, once per
window), and the mean velocity of the move over the track's cells (``velocity``) and of
the prior (``prior``) are compared with the object's mean velocity over the first second
ahead (the centroid of its cells at ``k + 9`` against ``k - 1``, both in frame ``k - 1``'s
axes; objects that touch the grid's edge are left out), in m/s: mean and median error on
the tracks whose object moves (over :data:`MOVING_FROM_MPS`), and the median speed along
the true direction as a share of the true speed (``<v, t> / |t|^2``: under 1 where the
move is too slow, negative where it goes backwards). A line ``masks`` per predictor gives
how much of the moving objects of frame ``k - 1`` the grown mask covers. The ``model``
line says whether its five metrics are the ones ``metrics/eval.json`` holds for the
predictor (``same_as_eval_json``: the scoring is ``evaluate``'s; meaningful for the
checkpoints that ``evaluate`` scored).

    python benchmarks/motion_bounds.py [override ...] [--predictors double_prong_flow_ego ...]
        [--variants model prior_untrained ...]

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


def true_velocity(
    flow: torch.Tensor, labelled: torch.Tensor, fallback: torch.Tensor, res: float
) -> torch.Tensor:
    """``(B, 2, H, W)`` float32: the true velocity of frame ``k - 1``, cells per frame along
    the vehicle axes, from its backward ``flow (B, 2, H, W)`` (metres; NaN unknown: 0) on
    the windows with motion labels (``labelled (B,)`` bool), ``fallback (B, 2, H, W)`` on
    the others."""
    velocity = -torch.nan_to_num(flow.float(), nan=0.0) / res
    return torch.where(labelled.view(-1, 1, 1, 1), velocity, fallback.float())


def object_centroid(
    object_id: np.ndarray,
    poses: np.ndarray,
    frame: int,
    reference: int,
    object_number: int,
    res: float,
) -> np.ndarray | None:
    """Centroid ``(x, y)`` (metres, frame ``reference``'s vehicle frame) of the cells of
    object ``object_number`` in ``frame`` of a window's ``object_id (T, H, W)`` with its
    ``poses (T, 4, 4)`` (world from vehicle); None where the object has no cell there or
    touches the grid's edge."""
    rows, cols = np.nonzero(object_id[frame] == object_number)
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
    """``(tracks, coverage)`` of one network batch: per track, a dict of the matched
    object's mean velocity over the first second (``truth``), the move's (``velocity``) and
    the prior's (``prior``), ``(2,)`` m/s along frame ``k - 1``'s axes; per moving object of
    frame ``k - 1``, ``(moving cells, share of them in the grown mask, whether a track
    covers one)``."""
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
        for object_number in np.unique(object_id[b, k - 1][moving[b] & (object_id[b, k - 1] >= 0)]):
            cells = (object_id[b, k - 1] == object_number) & moving[b]
            coverage.append(
                (int(cells.sum()), float(masked[b][cells].mean()), bool(objects[b][cells].any()))
            )
        for track in range(1, int(objects[b].max()) + 1):
            cells = objects[b] == track
            ids = object_id[b, k - 1][cells]
            ids = ids[ids >= 0]
            if ids.size == 0:
                continue
            numbers, counts = np.unique(ids, return_counts=True)  # ids may be 31-bit hashes
            object_number = int(numbers[counts.argmax()])
            start = object_centroid(object_id[b], poses[b], k - 1, k - 1, object_number, res)
            end = object_centroid(object_id[b], poses[b], k - 1 + AHEAD, k - 1, object_number, res)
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
            velocity = true_velocity(state["flow"], state["labelled"], velocity, res)
        state.update(objects=objects, velocity=velocity, prior=prior)
        return features, velocity

    def recorded_prongs(lit_module, batch, steps):
        device = batch["masses"].device
        state["flow"] = batch["flow"][:, observed - 1].to(device)
        labelled = batch.get("motion_labels")
        if labelled is None:
            labelled = torch.ones(batch["masses"].shape[0], dtype=torch.bool)
        state["labelled"] = torch.as_tensor(labelled).bool().to(device)
        out = prongs(lit_module, batch, steps)
        if steps >= AHEAD and state.get("objects") is not None:
            state["mask"] = out["mask"]
            found, covered = track_records(batch, state, observed, res)
            tracks.extend(found)
            coverage.extend(covered)
        return out

    network.motion = swapped_motion
    family.prongs = recorded_prongs


def velocity_errors(tracks: list) -> dict:
    """Summary of :func:`track_records`' tracks whose object moves: the mean and median
    error (m/s) of the move's and the prior's velocity, and their median speed along the
    true direction as a share of the true speed."""
    moving = [t for t in tracks if np.linalg.norm(t["truth"]) > MOVING_FROM_MPS]
    row: dict = {"tracks": len(tracks), "moving_tracks": len(moving)}
    if not moving:
        return row
    speed = np.array([np.linalg.norm(t["truth"]) for t in moving])
    for key in ("velocity", "prior"):
        error = np.array([np.linalg.norm(t[key] - t["truth"]) for t in moving])
        along = np.array([np.dot(t[key], t["truth"]) for t in moving]) / speed**2
        row[f"{key}_error_mps_mean"] = round(float(error.mean()), 3)
        row[f"{key}_error_mps_median"] = round(float(np.median(error)), 3)
        row[f"{key}_speed_along_truth_median"] = round(float(np.median(along)), 3)
    row["true_speed_mps_median"] = round(float(np.median(speed)), 3)
    return row


def measure(cfg, name: str, variants: tuple[str, ...] = VARIANTS) -> list[dict]:
    """The JSON lines of predictor ``name``: one per variant of ``variants``, and its
    ``masks`` line with the ``model`` variant."""
    metric_options = OmegaConf.to_container(cfg.evaluate.metrics, resolve=True)
    evaluated = Path(cfg.paths.metrics) / "eval.json"
    lines = []
    for variant in variants:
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
            if all(metric in written for metric in METRICS):
                line["same_as_eval_json"] = all(
                    written[metric] is not None
                    and row[metric] is not None
                    and abs(written[metric] - row[metric]) < 1e-6
                    for metric in METRICS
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
    parser.add_argument(
        "--variants", nargs="+", choices=VARIANTS, default=list(VARIANTS), help="default: all"
    )
    parser.add_argument("overrides", nargs="*", help="Hydra overrides, key=value")
    args = parser.parse_args()
    logging.disable(logging.WARNING)
    cfg = compose_conf(list(args.overrides))
    root = Path(cfg.evaluate.checkpoint_root)
    flow_entries = [n for n, e in cfg.predictors.items() if e.family == "double_prong_flow"]
    for name in args.predictors or [n for n in flow_entries if (root / n / "mode2.ckpt").exists()]:
        for line in measure(cfg, name, tuple(args.variants)):
            print(json.dumps(line), flush=True)


if __name__ == "__main__":
    main()
