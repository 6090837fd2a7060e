"""The networks' part of a sweep: the segmenter's dynamic mask, and the predictor's forecast
of the window of observed sweeps, written into the sweep's :class:`ForecastRecord`.

* :func:`segment`: the trained segmenter (``SegmenterModule.predict_step``) on
  :func:`dynocc.lit.segmenter_data.encode_input` (what ``generate_masks`` runs);
* :func:`forecast_window`: the trained predictor (``PredictorModule.forecast``) on the last
  ``observed`` eOGMs (rounded to float16 as the grid store keeps them) and masks (what
  ``evaluate`` runs), with future poses extrapolated at constant velocity from the observed
  ones, or a planner's poses when the caller passes them; a compensated model's inputs are
  first warped into the current vehicle frame;
* :func:`segmenter_channels` and :func:`predictor_window`: what a checkpoint says about the
  RGM channels the segmenter reads and the predictor's window, checked against the stream.

Units and frames: masses ``(2, H, W)`` float32 (m_O, m_F), masks ``(H, W)`` bool, poses
``(4, 4)`` float64 world-from-vehicle; the forecast is 0.1 s steps ahead, in the current
vehicle frame and each in its own future vehicle frame.
"""

from __future__ import annotations

import copy
import numbers
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np
import torch

from dynocc.baselines import constant_velocity_poses
from dynocc.errors import ConfigError
from dynocc.lit.checkpoints import CheckpointError
from dynocc.lit.ego_frame import window_in_reference_frame
from dynocc.lit.predictor import PredictorModule
from dynocc.lit.segmenter import SegmenterModule
from dynocc.lit.segmenter_data import encode_input
from dynocc.runtime.backends import OnnxFamily, network_context
from dynocc.runtime.records import ForecastRecord

DEFAULT_HORIZON = 15  # predicted sweeps of a checkpoint that does not record its window


class PredictorWindow(NamedTuple):
    """The predictor a stream runs and its window, in sweeps."""

    predictor: PredictorModule  # the module passed in, or its copy for a shorter window
    observed: int
    horizon: int
    mask_source: str | None  # "predicted" or "none" (what its window's masks hold)


def segmenter_channels(segmenter: SegmenterModule, rgm_offsets: Sequence[int]) -> list[int]:
    """The indices into ``rgm_offsets`` (the representation's RGMs) of the RGM channels the
    segmenter reads (its ``rgm_offsets`` hyper-parameter, frames), in its order."""
    offsets = segmenter.hparams.get("rgm_offsets")
    if offsets is None:
        raise CheckpointError(
            "the segmenter does not record its rgm_offsets (trained before "
            "dynocc.runtime): re-run train_segmenter"
        )
    missing = [k for k in offsets if k not in rgm_offsets]
    if missing:
        raise ConfigError(
            f"the segmenter reads RGM offsets {list(offsets)}, the representation "
            f"makes {rgm_offsets}"
        )
    return [rgm_offsets.index(int(k)) for k in offsets]


def predictor_window(
    predictor: PredictorModule, observed_frames: int | None, has_segmenter: bool
) -> PredictorWindow:
    """The predictor's window: the observed sweeps it was trained on, or ``observed_frames``
    (from 2 to that number; the module is then copied with that window, the one passed in
    is left as it is), and the sweeps it predicts. ConfigError / CheckpointError for a
    window the stream cannot run: ground-truth masks, predicted masks without a segmenter,
    a shorter window of an exported network."""
    trained = int(predictor.hparams.observed)
    window = predictor.hparams.get("window")
    # A checkpoint written before the window was recorded: the paper's 5 + 15.
    horizon = int(window) - trained if window else DEFAULT_HORIZON
    if horizon < 1:
        raise CheckpointError(
            f"the predictor's window {window} leaves no frame to predict after {trained} observed"
        )
    observed = trained
    if observed_frames is not None:
        integral = isinstance(observed_frames, numbers.Integral)
        if isinstance(observed_frames, bool) or not integral or not 2 <= observed_frames <= trained:
            raise ConfigError(
                f"observed_frames must be an integer from 2 (the future poses "
                f"extrapolate the last two) to the {trained} the predictor was "
                f"trained on, got {observed_frames!r}"
            )
        if observed_frames != trained:  # the families read it from the hparams
            if isinstance(predictor.family, OnnxFamily):
                raise ConfigError(
                    "observed_frames: this predictor's network is already exported "
                    f"for {trained} observed frames; pass its torch module"
                )
            observed = int(observed_frames)
            predictor = copy.deepcopy(predictor)
            predictor.hparams.observed = observed
            # the copy's window is its observed frames and the same horizon
            predictor.hparams.window = observed + horizon
    mask_source = predictor.hparams.get("mask_source")
    if mask_source == "gt":
        raise ConfigError(
            "the predictor was trained on ground-truth masks, which a stream does not "
            "have: use one trained on predicted masks (or none)"
        )
    if mask_source == "predicted" and not has_segmenter:
        raise ConfigError("the predictor reads predicted masks: pass the segmenter")
    return PredictorWindow(predictor, observed, horizon, mask_source)


def segment(
    segmenter: SegmenterModule,
    sgm: np.ndarray,
    rgm: np.ndarray,
    channels: list[int],
    bf16: bool,
) -> tuple[np.ndarray, np.ndarray]:
    """``(probability, mask)``: the ``(H, W)`` float32 probability of "dynamic" and the
    ``(H, W)`` bool mask of one sweep, from its ``(H, W)`` uint8 SGM and the ``channels`` of
    its ``(K, H, W)`` uint8 RGMs (:func:`segmenter_channels`); ``bf16``: under autocast."""
    inputs = torch.from_numpy(encode_input(sgm, rgm[channels])[None])
    with torch.inference_mode(), network_context(bf16):
        out = segmenter.predict_step(inputs, 0)
    return out["probability"][0].float().numpy(), out["mask"][0].numpy()


def forecast_window(
    record: ForecastRecord,
    predictor: PredictorModule,
    observed_sweeps: Sequence[tuple[np.ndarray, np.ndarray, np.ndarray]],
    planned: np.ndarray | None,
    horizon: int,
    ego_mask: np.ndarray,
    bf16: bool,
) -> None:
    """The forecast of the next ``horizon`` sweeps into ``record`` (``future``,
    ``future_poses``, ``future_pose_source`` and the own-frame forecast, which a compensated
    model makes on first access).

    Args:
        observed_sweeps: the window's observed sweeps, oldest first, as many as the
            predictor observes: ``(masses (2, H, W) float32 as the store rounds them,
            mask (H, W) bool, pose (4, 4))`` each.
        planned: ``(horizon, 4, 4)`` world-from-vehicle poses of the next sweeps, or None:
            constant velocity from the observed ones.
        ego_mask: ``(H, W)`` bool ego footprint.
        bf16: the networks under bf16 autocast.
    """
    masses, masks, poses = (np.stack(x) for x in zip(*observed_sweeps))
    k, steps = len(observed_sweeps), horizon
    if planned is not None:
        window_poses = np.concatenate([poses, planned])
        source = "recorded"
    else:  # only the observed poses are read
        window_poses = constant_velocity_poses(
            np.concatenate([poses, np.repeat(poses[-1:], steps, axis=0)]), k
        )
        source = "constant_velocity"

    def padded(frames: np.ndarray) -> torch.Tensor:  # (1, k + steps, ...): zero future
        window = np.zeros((k + steps, *frames.shape[1:]), np.float32)
        window[:k] = frames
        return torch.from_numpy(window)[None]

    batch = {
        "masses": padded(masses),
        "mask": padded(masks[:, None]),
        "poses": torch.from_numpy(window_poses)[None],
    }
    if predictor.compensated:
        # The network's inputs in the current vehicle frame: only the observed frames are
        # read, so only they are warped (what the dataset's fixed_* tensors hold).
        res = float(predictor.hparams.resolution_m)
        fixed = window_in_reference_frame(
            batch["masses"][:, :k],
            {"mask": batch["mask"][:, :k]},
            batch["poses"][:, :k],
            k - 1,
            res,
            torch.from_numpy(ego_mask),
        )
        for key in ("masses", "mask", "footprint"):
            value = fixed[key]
            window = value.new_zeros((1, k + steps, *value.shape[2:]))
            window[:, :k] = value
            batch[f"fixed_{key}"] = window
        batch["fixed_true_mask"] = torch.zeros_like(batch["fixed_mask"])
    compensated = predictor.compensated
    with torch.inference_mode(), network_context(bf16):
        own, current, used = predictor.forecast(
            batch, pose_source=source, in_own_frames=not compensated
        )
    if compensated:  # the warp into each future frame waits until it is asked for
        # its own copies: the record's arrays may be changed in place before it is read,
        # and a view of the window would keep all of it alive
        inputs = (current.clone(), batch["masses"][:, k - 1].clone(), used.clone())

        def make_own_frames() -> np.ndarray:  # the record keeps no forecaster
            with torch.inference_mode(), network_context(bf16):
                return predictor.own_frames(*inputs)[0].float().numpy()

        record._make_own_frames = make_own_frames
    else:
        record._own_frames = own[0].float().numpy()
    record.future = current[0].float().numpy()
    record.future_poses = used[0, k:].numpy()
    record.future_pose_source = source


__all__ = [
    "DEFAULT_HORIZON",
    "PredictorWindow",
    "forecast_window",
    "predictor_window",
    "segment",
    "segmenter_channels",
]
