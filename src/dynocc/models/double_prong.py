"""Double-prong PredNet (Toyungyernsub et al. 2021/2022): a static and a dynamic PredNet
whose predicted eOGMs are fused by Dempster's rule (``docs/method.md``, "Double-prong
prediction").

The static prong sees ``masses * (1 - M)``, the dynamic prong ``masses * M`` (``M`` the
binary dynamic mask per cell and frame); each predicts its own next frames, and
:func:`dempster_fuse` combines the two predictions into the full eOGM.

Difference from the predecessor's code: its fusion used ``K = sO dF - sF dO`` and capped it
at 0.99; here K has the plus sign of Dempster's rule and total conflict gives the vacuous
mass, exactly as :func:`dynocc.grids.evidential.dempster_combine`.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from dynocc.grids.evidential import TOTAL_CONFLICT_EPS
from dynocc.models import register
from dynocc.models.prednet import PredNet


def valid_masses(m_o: torch.Tensor, m_f: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Clip to [0, 1] and scale the pair down where ``m_O + m_F > 1`` (differentiable a.e.)."""
    m_o = m_o.clamp(0.0, 1.0)
    m_f = m_f.clamp(0.0, 1.0)
    scale = 1.0 / torch.clamp(m_o + m_f, min=1.0)
    return m_o * scale, m_f * scale


def dempster_fuse(
    static: torch.Tensor, dynamic: torch.Tensor, eps: float = TOTAL_CONFLICT_EPS
) -> torch.Tensor:
    """Dempster's rule of two ``(m_O, m_F)`` mass tensors ``(B, 2, H, W)`` (channel dim 1;
    any leading / trailing shape with the channel on dim ``-3`` works, e.g. ``(B, T, 2, H,
    W)``) -> the same shape.

    ``K = sO dF + sF dO``; ``m_O = (sO dO + sOF dO + sO dOF) / (1 - K)``, symmetric for F,
    with ``m_OF = 1 - m_O - m_F`` of each source. Inputs are first made valid masses
    (:func:`valid_masses`: network outputs in [0, 1] per channel may sum above 1); valid
    inputs are unchanged, so the result agrees with the numpy reference. Where ``1 - K <=
    eps`` (total conflict) the result is vacuous ``(0, 0)``, with zero (finite) gradient;
    the division uses a safe denominator there so backward never sees 0/0.
    """
    if static.shape != dynamic.shape or static.shape[-3] != 2:
        raise ValueError(
            f"static and dynamic must share a shape with 2 channels on dim -3, got "
            f"{tuple(static.shape)} and {tuple(dynamic.shape)}"
        )
    s_o, s_f = valid_masses(static[..., 0, :, :], static[..., 1, :, :])
    d_o, d_f = valid_masses(dynamic[..., 0, :, :], dynamic[..., 1, :, :])
    s_of = 1.0 - s_o - s_f
    d_of = 1.0 - d_o - d_f
    normaliser = 1.0 - (s_o * d_f + s_f * d_o)
    total = normaliser <= eps
    safe = torch.where(total, torch.ones_like(normaliser), normaliser)
    zero = torch.zeros_like(normaliser)
    m_o = torch.where(total, zero, (s_o * d_o + s_of * d_o + s_o * d_of) / safe)
    m_f = torch.where(total, zero, (s_f * d_f + s_of * d_f + s_f * d_of) / safe)
    m_o, m_f = valid_masses(m_o, m_f)
    return torch.stack([m_o, m_f], dim=-3)


@register("predictor_network", "double_prong")
class DoubleProng(nn.Module):
    """Static and dynamic PredNet prongs fused by Dempster's rule.

    Args:
        in_channels: mass channels (2: ``m_O, m_F``).
        static_stack, dynamic_stack: PredNet ``stack_sizes`` of the two prongs (paper:
            ``(2, 48, 96)`` and ``(2, 48)``, 3x3 filters everywhere: 1,878,716 parameters
            here against the paper's 1.8 M).
        static_r_stack, dynamic_r_stack: PredNet ``r_stack_sizes`` (default = stacks).
        filter_size: kernel size of every convolution of both prongs.
        clip_output: clip each prong's layer-0 prediction at 1.
        feedback: prediction-mode feedback of both prongs (see :class:`PredNet`).

    Prediction mode (``observed = k``): the dynamic mask of a future frame is unknown, so
    from ``t = k`` on neither the masses nor the mask are read; each prong feeds back its
    own prediction (the prongs run free, independently). The fused output is never fed
    back: it is a function of the two prong outputs at the same step, so feeding each prong
    its own share keeps the split consistent without a future mask.
    """

    def __init__(
        self,
        in_channels: int = 2,
        static_stack: Sequence[int] = (2, 48, 96),
        dynamic_stack: Sequence[int] = (2, 48),
        static_r_stack: Sequence[int] | None = None,
        dynamic_r_stack: Sequence[int] | None = None,
        filter_size: int = 3,
        clip_output: bool = True,
        feedback: str = "current",
    ):
        super().__init__()
        common = dict(
            in_channels=in_channels,
            a_filter=filter_size,
            ahat_filter=filter_size,
            r_filter=filter_size,
            clip_output=clip_output,
            feedback=feedback,
        )
        self.static = PredNet(stack_sizes=static_stack, r_stack_sizes=static_r_stack, **common)
        self.dynamic = PredNet(stack_sizes=dynamic_stack, r_stack_sizes=dynamic_r_stack, **common)

    @staticmethod
    def split(masses: torch.Tensor, mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(static, dynamic)`` inputs ``masses * (1 - M)`` and ``masses * M``, each
        ``(B, T, 2, H, W)``; ``mask`` is ``(B, T, 1, H, W)`` or ``(B, T, H, W)`` in {0, 1}
        (soft masks in [0, 1] also work)."""
        if mask.ndim == masses.ndim - 1:
            mask = mask.unsqueeze(2)
        if mask.ndim != masses.ndim or mask.shape[2] != 1:
            raise ValueError(
                f"mask must be (B, T, 1, H, W) or (B, T, H, W), got {tuple(mask.shape)}"
            )
        mask = mask.to(masses.dtype)
        return masses * (1.0 - mask), masses * mask

    def forward(
        self, masses: torch.Tensor, mask: torch.Tensor, observed: int | None = None
    ) -> dict[str, torch.Tensor]:
        """Predict ``masses (B, T, 2, H, W)`` split by ``mask`` (see :meth:`split`).

        Returns (all at step t the prediction of frame t from the frames before it, as in
        :class:`PredNet`):
            ``fused (B, T, 2, H, W)``: Dempster fusion of the two prong predictions, the
            predicted full eOGM ``(m_O, m_F)``.
            ``static``, ``dynamic (B, T, 2, H, W)``: each prong's prediction (layer 0).
            ``errors_static (B, T, L_s)``, ``errors_dynamic (B, T, L_d)``: per-layer mean
            errors of the prongs (``[..., 0]`` for the mode-1 layer-0 loss).
        """
        static_in, dynamic_in = self.split(masses, mask)
        out_s = self.static(static_in, observed)
        out_d = self.dynamic(dynamic_in, observed)
        return {
            "fused": dempster_fuse(out_s["predictions"], out_d["predictions"]),
            "static": out_s["predictions"],
            "dynamic": out_d["predictions"],
            "errors_static": out_s["errors"],
            "errors_dynamic": out_d["errors"],
        }


__all__ = ["DoubleProng", "dempster_fuse", "valid_masses"]
