"""Segmentation losses: Lovasz-softmax (Berman, Rannen Triki, Blaschko, CVPR 2018) and
class-weighted cross-entropy, both restricted to a per-cell validity mask.

Lovasz-softmax
    For each class ``c`` with foreground ``f_i = [y_i = c]`` and errors
    ``e_i = |f_i - p_i(c)|`` over the valid cells, sort the errors in decreasing order
    (permutation ``pi``) and take ``loss_c = sum_k e_pi(k) * g_k`` where ``g`` is the discrete
    derivative of the Jaccard loss along the sorted foreground:
    ``J_k = 1 - |F - F_k| / |F + B_k|`` (``F_k``, ``B_k`` the foreground / background cells
    among the first ``k``), ``g_1 = J_1``, ``g_k = J_k - J_{k-1}``. This is the Lovasz
    extension of ``1 - IoU_c``: it equals ``1 - IoU_c`` for 0/1 predictions and is a tight
    convex surrogate in between. The loss averages ``loss_c`` over the classes present in the
    labels (Berman's ``classes="present"``).

Class weights
    :func:`inverse_frequency_weights` follows LiDAR-MOS: ``w_c = 1 / (freq_c + 0.001)``, then
    divided by the smallest weight so the most frequent class has weight 1 (about 1 static vs
    about 300 moving on SemanticKITTI). Cross-entropy here is a weighted *mean*
    (``sum w_y nll / sum w_y``, as ``torch.nn.functional.cross_entropy``), so a common scale
    of the weights cancels; the normalisation only makes them readable.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F


def inverse_frequency_weights(counts, epsilon: float = 0.001, power: float = 1.0) -> torch.Tensor:
    """``(C,)`` class counts -> ``(C,)`` float32 weights ``(1 / (freq + epsilon)) ** power``,
    scaled to a minimum weight of 1 (``power`` 1: LiDAR-MOS; 0.5: square root; 0: uniform)."""
    counts = torch.as_tensor(np.asarray(counts, dtype=np.float64))
    total = counts.sum()
    if total <= 0:
        raise ValueError("class counts are all zero: no valid cells to compute weights from")
    weights = (1.0 / (counts / total + epsilon)) ** power
    return (weights / weights.min()).to(torch.float32)


def _lovasz_grad(fg_sorted: torch.Tensor) -> torch.Tensor:
    """Gradient of the Lovasz extension of the Jaccard loss w.r.t. sorted errors. ``(P,)``."""
    total = fg_sorted.sum()
    intersection = total - fg_sorted.cumsum(0)
    union = total + (1.0 - fg_sorted).cumsum(0)
    jaccard = 1.0 - intersection / union
    if fg_sorted.numel() > 1:
        jaccard = torch.cat((jaccard[:1], jaccard[1:] - jaccard[:-1]))
    return jaccard


def lovasz_softmax_flat(probs: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
    """Lovasz-softmax over cells: ``probs (P, C)`` (softmax output), ``labels (P,)`` int.

    Returns a scalar; zero (with a graph) when ``P == 0``.
    """
    if probs.numel() == 0:
        return probs.sum() * 0.0
    losses = []
    for c in range(probs.shape[1]):
        fg = (labels == c).to(probs.dtype)
        if fg.sum() == 0:
            continue
        errors = (fg - probs[:, c]).abs()
        errors_sorted, order = torch.sort(errors, descending=True)
        losses.append(torch.dot(errors_sorted, _lovasz_grad(fg[order])))
    return torch.stack(losses).mean()


def lovasz_softmax(
    logits: torch.Tensor,
    labels: torch.Tensor,
    valid: torch.Tensor | None = None,
    per_image: bool = False,
) -> torch.Tensor:
    """Lovasz-softmax loss of ``logits (B, C, H, W)`` against ``labels (B, H, W)`` int.

    Args:
        valid: ``(B, H, W)`` bool, cells to include (None: all).
        per_image: average the loss of each image (images without valid cells left out)
            instead of computing it once over all valid cells of the batch.
    """
    probs = logits.softmax(dim=1)
    if valid is None:
        valid = torch.ones_like(labels, dtype=torch.bool)
    if not per_image:
        flat = probs.permute(0, 2, 3, 1)[valid]
        return lovasz_softmax_flat(flat, labels[valid])
    losses = [
        lovasz_softmax_flat(p.permute(1, 2, 0)[v], y[v])
        for p, y, v in zip(probs, labels, valid)
        if v.any()
    ]
    return torch.stack(losses).mean() if losses else probs.sum() * 0.0


def masked_cross_entropy(
    logits: torch.Tensor,
    labels: torch.Tensor,
    valid: torch.Tensor | None = None,
    weight: torch.Tensor | None = None,
    per_image: bool = False,
) -> torch.Tensor:
    """Class-weighted cross-entropy over valid cells: ``sum w_y nll / sum w_y``.

    ``logits (B, C, H, W)``, ``labels (B, H, W)`` int, ``valid (B, H, W)`` bool, ``weight (C,)``.
    ``per_image``: the weighted mean of each image, averaged over images with valid cells.
    Zero (with a graph) when no cell is valid.
    """
    nll = F.cross_entropy(logits, labels, reduction="none")  # (B, H, W)
    cell_weight = weight[labels] if weight is not None else torch.ones_like(nll)
    if valid is not None:
        cell_weight = cell_weight * valid.to(nll.dtype)
    if per_image:
        numerator = (cell_weight * nll).flatten(1).sum(1)
        denominator = cell_weight.flatten(1).sum(1)
        keep = denominator > 0
        if not keep.any():
            return logits.sum() * 0.0
        return (numerator[keep] / denominator[keep]).mean()
    denominator = cell_weight.sum()
    if denominator <= 0:
        return logits.sum() * 0.0
    return (cell_weight * nll).sum() / denominator


__all__ = [
    "inverse_frequency_weights",
    "lovasz_softmax",
    "lovasz_softmax_flat",
    "masked_cross_entropy",
]
