"""PredRNN++ (Wang et al. 2018) next-frame predictor for evidential grids, written after the
public PredRNN++ structure (see ``docs/baselines.md``, "PredRNN++"), plus the frame loop shared
with MIM (``dynocc.models.mim``).

Frame loop (both predictors)::

    frames (B, T, C, H, W) --step t = 0..T-2--> predictions (B, T - 1, C, H, W)

Step ``t`` reads one input frame and predicts frame ``t + 1``; ``out[:, t]`` is the prediction
of ``frames[:, t + 1]``. The input of step ``t`` is

* ``frames[:, t]`` for ``t < observed`` (the observed context);
* for ``t >= observed``: the model's own prediction of frame ``t`` (``out[:, t - 1]``), unless
  ``teacher_forcing_mask[b, t - observed]`` is True, in which case ``frames[b, t]`` (scheduled
  sampling, per sequence and step). ``teacher_forcing_mask`` has shape
  ``(B, T - 1 - observed)``; ``None`` (test time) always feeds back the model's outputs, so
  frames at index ``>= observed`` are never read.

Gradients flow through the fed-back predictions. ``1 <= observed <= T - 1``; training with full
teacher forcing is ``observed = T - 1`` (or an all-True mask).

Each input frame is cut into ``patch_size x patch_size`` patches (space-to-depth,
``C -> C * patch_size**2`` channels at ``H / patch_size x W / patch_size``); the top hidden state
is mapped back to patch channels by a 1x1 conv and depth-to-space. Outputs pass through a
sigmoid, so every channel is in ``[0, 1]`` (valid masses); with ``renormalise=True`` (needs
``C == 2``, channels ``(m_O, m_F)``) each pixel is further divided by ``max(1, m_O + m_F)`` so
that ``m_O + m_F <= 1`` and ``m_OF = 1 - m_O - m_F >= 0``.

By default weights, inputs and states use the channels-last layout (``channels_last=True``;
about 1.3x faster forward and backward on CPU, measured; results are the same either way). All
recurrent state lives in local variables of ``forward`` (nothing is kept on the module), so
consecutive batches may have any size.

PredRNN++ stack (``L = len(num_hidden)`` layers, at least 2)::

    x_t --CausalLSTM 1--> h1 --GHU--> z --CausalLSTM 2--> h2 --> ... --CausalLSTM L--> hL --1x1-->
    spatial memory m: layer 1 -> 2 -> ... -> L at step t, then layer L (t) -> layer 1 (t + 1)

Default size: 4 layers x 28 hidden channels, filter 5, patch 4, ``in_channels = 2``
(32 channels after space-to-depth): 1.83 M parameters, sized to the paper's 1.8 M (the
Moving-MNIST PredRNN++ uses 4 x 128). No layer norm, as in that config.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch
from torch import nn
from torch.nn import functional as F

from dynocc.models import count_parameters, register

FORGET_BIAS = 1.0


def _conv(in_channels: int, out_channels: int, kernel_size: int, bias: bool = False) -> nn.Conv2d:
    return nn.Conv2d(in_channels, out_channels, kernel_size, padding=kernel_size // 2, bias=bias)


def zeros_state(x: torch.Tensor, channels: int) -> torch.Tensor:
    """Zero ``(B, channels, h, w)`` state like ``x (B, C, h, w)``, in ``x``'s memory layout."""
    batch, _, height, width = x.shape
    channels_last = not x.is_contiguous() and x.is_contiguous(memory_format=torch.channels_last)
    layout = torch.channels_last if channels_last else torch.contiguous_format
    return x.new_zeros(batch, channels, height, width).contiguous(memory_format=layout)


def scheduled_sampling_mask(
    batch: int,
    steps: int,
    probability: float,
    generator: torch.Generator | None = None,
    device: torch.device | str | None = None,
) -> torch.Tensor:
    """Bool ``(batch, steps)`` teacher-forcing mask: True (use the ground-truth frame) with
    ``probability``, independently per sequence and step. ``steps = T - 1 - observed``.

    ``probability`` 1.0 is full teacher forcing, 0.0 always feeds back predictions (PredRNN++
    anneals it from 1.0 down by 2e-5 per iteration).
    """
    if not 0.0 <= probability <= 1.0:
        raise ValueError(f"probability must be in [0, 1], got {probability}")
    uniform = torch.rand((batch, steps), generator=generator, device=device)
    return uniform < probability


class CausalLSTMCell(nn.Module):
    """PredRNN++ causal LSTM cell. ``x (B, C_in, h, w)``, ``h, c (B, N, h, w)``,
    ``m (B, C_m, h, w)`` -> new ``h, c, m`` (each ``(B, N, h, w)``).

    Temporal memory first: ``c' = f * c + i * g`` with gates from ``x`` (4 of its 7 maps),
    ``h`` (4) and ``c`` (3), forget bias 1. The causal cascade: ``c'`` is convolved into 4 maps
    that, with 3 maps from ``m`` and the other 3 from ``x``, drive the spatial memory
    ``m' = f' * tanh(W m) + i' * g'``. The output gate sees ``x``, ``h``, ``c'`` and ``m'``;
    ``h' = o * tanh(1x1 conv [c', m'])``. The output gate uses tanh, as in the paper's
    equations and the public code. Convs have no bias.
    """

    def __init__(
        self, in_channels: int, memory_channels: int, num_hidden: int, filter_size: int = 5
    ):
        super().__init__()
        n = num_hidden
        self.num_hidden = n
        self.conv_x = _conv(in_channels, 7 * n, filter_size)
        self.conv_h = _conv(n, 4 * n, filter_size)
        self.conv_c = _conv(n, 3 * n, filter_size)
        self.conv_m = _conv(memory_channels, 3 * n, filter_size)
        self.conv_c2m = _conv(n, 4 * n, filter_size)
        self.conv_om = _conv(n, n, filter_size)
        self.conv_cell = _conv(2 * n, n, 1)

    def forward(
        self, x: torch.Tensor, h: torch.Tensor, c: torch.Tensor, m: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        i_x, g_x, f_x, o_x, i_xm, g_xm, f_xm = self.conv_x(x).chunk(7, dim=1)
        i_h, g_h, f_h, o_h = self.conv_h(h).chunk(4, dim=1)
        i_c, g_c, f_c = self.conv_c(c).chunk(3, dim=1)

        i = torch.sigmoid(i_x + i_h + i_c)
        f = torch.sigmoid(f_x + f_h + f_c + FORGET_BIAS)
        g = torch.tanh(g_x + g_h + g_c)
        c_new = f * c + i * g

        i_cm, g_cm, f_cm, o_c = self.conv_c2m(c_new).chunk(4, dim=1)
        i_m, f_m, m_m = self.conv_m(m).chunk(3, dim=1)
        i_ = torch.sigmoid(i_cm + i_xm + i_m)
        f_ = torch.sigmoid(f_cm + f_xm + f_m + FORGET_BIAS)
        g_ = torch.tanh(g_cm + g_xm)
        m_new = f_ * torch.tanh(m_m) + i_ * g_

        o = torch.tanh(o_x + o_h + o_c + self.conv_om(m_new))
        h_new = o * torch.tanh(self.conv_cell(torch.cat([c_new, m_new], dim=1)))
        return h_new, c_new, m_new


class GHU(nn.Module):
    """Gradient highway unit: ``x (B, N, h, w)``, ``z_prev (B, N, h, w)`` -> ``z (B, N, h, w)``.

    ``p = tanh(.)``, ``u = sigmoid(.)`` from convs of ``x`` and ``z_prev``;
    ``z = u * p + (1 - u) * z_prev``.
    """

    def __init__(self, num_hidden: int, filter_size: int = 5):
        super().__init__()
        self.conv_x = _conv(num_hidden, 2 * num_hidden, filter_size, bias=True)
        self.conv_z = _conv(num_hidden, 2 * num_hidden, filter_size, bias=True)

    def forward(self, x: torch.Tensor, z_prev: torch.Tensor) -> torch.Tensor:
        p, u = (self.conv_x(x) + self.conv_z(z_prev)).chunk(2, dim=1)
        u = torch.sigmoid(u)
        return u * torch.tanh(p) + (1.0 - u) * z_prev


class PatchRecurrentPredictor(nn.Module):
    """Frame loop, patching and output head shared by PredRNN++ and MIM (see the module
    docstring for the exact input schedule). Subclasses implement ``init_state`` and ``step``.

    ``forward(frames (B, T, C, H, W), observed, teacher_forcing_mask (B, T - 1 - observed) |
    None) -> (B, T - 1, C, H, W)``.
    """

    def __init__(
        self,
        in_channels: int,
        top_hidden: int,
        patch_size: int,
        renormalise: bool,
        channels_last: bool,
    ):
        super().__init__()
        if patch_size < 1:
            raise ValueError(f"patch_size must be >= 1, got {patch_size}")
        if renormalise and in_channels != 2:
            raise ValueError("renormalise=True needs the two mass channels (m_O, m_F)")
        self.in_channels = in_channels
        self.patch_size = patch_size
        self.renormalise = renormalise
        # Subclasses move their weights to this layout at the end of __init__.
        self.memory_format = torch.channels_last if channels_last else torch.contiguous_format
        self.patch_channels = in_channels * patch_size**2
        self.head = nn.Conv2d(top_hidden, self.patch_channels, kernel_size=1)

    def init_state(self, x: torch.Tensor) -> Any:
        """Zero recurrent state for patched input ``x (B, C * p * p, h, w)``."""
        raise NotImplementedError

    def step(self, x: torch.Tensor, state: Any) -> tuple[torch.Tensor, Any]:
        """One time step on patched ``x``; returns the top hidden state and the new state."""
        raise NotImplementedError

    def _output(self, top: torch.Tensor) -> torch.Tensor:
        out = F.pixel_shuffle(torch.sigmoid(self.head(top)), self.patch_size)
        if self.renormalise:
            out = out / out.sum(dim=1, keepdim=True).clamp(min=1.0)
        return out

    def forward(
        self,
        frames: torch.Tensor,
        observed: int,
        teacher_forcing_mask: torch.Tensor | None = None,
    ) -> torch.Tensor:
        if frames.dim() != 5:
            raise ValueError(f"frames must be (B, T, C, H, W), got shape {tuple(frames.shape)}")
        batch, length, channels, height, width = frames.shape
        if channels != self.in_channels:
            raise ValueError(f"expected {self.in_channels} channels, got {channels}")
        p = self.patch_size
        if height % p or width % p:
            raise ValueError(f"H and W must be divisible by patch_size {p}, got {height}x{width}")
        if not 1 <= observed <= length - 1:
            raise ValueError(f"observed must be in [1, T - 1] = [1, {length - 1}], got {observed}")
        free_steps = length - 1 - observed
        if teacher_forcing_mask is not None:
            if tuple(teacher_forcing_mask.shape) != (batch, free_steps):
                raise ValueError(
                    f"teacher_forcing_mask must be (B, T - 1 - observed) = {(batch, free_steps)}, "
                    f"got {tuple(teacher_forcing_mask.shape)}"
                )
            teacher_forcing_mask = teacher_forcing_mask.to(device=frames.device, dtype=torch.bool)

        state = None
        predictions: list[torch.Tensor] = []
        for t in range(length - 1):
            if t < observed:
                frame = frames[:, t]
            elif teacher_forcing_mask is None:
                frame = predictions[-1]
            else:
                use_truth = teacher_forcing_mask[:, t - observed].view(batch, 1, 1, 1)
                frame = torch.where(use_truth, frames[:, t], predictions[-1])
            x = F.pixel_unshuffle(frame, p).contiguous(memory_format=self.memory_format)
            if state is None:
                state = self.init_state(x)
            top, state = self.step(x, state)
            predictions.append(self._output(top))
        return torch.stack(predictions, dim=1)


def _check_hidden(num_hidden: Sequence[int], minimum_layers: int) -> tuple[int, ...]:
    hidden = tuple(int(n) for n in num_hidden)
    if len(hidden) < minimum_layers or min(hidden) < 1:
        raise ValueError(f"need at least {minimum_layers} positive layer widths, got {hidden}")
    return hidden


@register("predictor_network", "predrnnpp")
class PredRNNpp(PatchRecurrentPredictor):
    """PredRNN++: causal LSTM stack with a gradient highway unit between layers 1 and 2.

    ``forward(frames (B, T, C, H, W), observed, teacher_forcing_mask (B, T - 1 - observed) |
    None = None) -> (B, T - 1, C, H, W)`` next-frame predictions of frames ``1 .. T - 1`` in
    ``[0, 1]`` (see the module docstring). ``H, W`` divisible by ``patch_size``.

    Defaults (4 x 28 hidden, filter 5, patch 4) give 1.83 M parameters at ``in_channels = 2``.
    """

    def __init__(
        self,
        in_channels: int = 2,
        num_hidden: Sequence[int] = (28, 28, 28, 28),
        filter_size: int = 5,
        patch_size: int = 4,
        renormalise: bool = False,
        channels_last: bool = True,
    ):
        hidden = _check_hidden(num_hidden, 2)
        super().__init__(in_channels, hidden[-1], patch_size, renormalise, channels_last)
        self.num_hidden = hidden
        cells = []
        for layer, n in enumerate(hidden):
            # Layer 2 reads the GHU output (width of layer 1); m arrives from the layer below,
            # or, for layer 1, from the top layer at the previous step.
            inputs = self.patch_channels if layer == 0 else hidden[layer - 1]
            cells.append(CausalLSTMCell(inputs, hidden[layer - 1], n, filter_size))
        self.cells = nn.ModuleList(cells)
        self.ghu = GHU(hidden[0], filter_size)
        self.to(memory_format=self.memory_format)

    def init_state(self, x: torch.Tensor) -> dict[str, Any]:
        return {
            "h": [zeros_state(x, n) for n in self.num_hidden],
            "c": [zeros_state(x, n) for n in self.num_hidden],
            "m": zeros_state(x, self.num_hidden[-1]),
            "z": zeros_state(x, self.num_hidden[0]),
        }

    def step(self, x: torch.Tensor, state: dict[str, Any]) -> tuple[torch.Tensor, dict[str, Any]]:
        h, c, m, z = list(state["h"]), list(state["c"]), state["m"], state["z"]
        h[0], c[0], m = self.cells[0](x, h[0], c[0], m)
        z = self.ghu(h[0], z)
        inputs = z
        for layer in range(1, len(self.cells)):
            h[layer], c[layer], m = self.cells[layer](inputs, h[layer], c[layer], m)
            inputs = h[layer]
        return h[-1], {"h": h, "c": c, "m": m, "z": z}


__all__ = [
    "CausalLSTMCell",
    "GHU",
    "PatchRecurrentPredictor",
    "PredRNNpp",
    "count_parameters",
    "scheduled_sampling_mask",
    "zeros_state",
]
