"""MIM, Memory In Memory (Wang et al. 2019), next-frame predictor for evidential grids, written
after the public MIM structure (see ``docs/baselines.md``, "MIM").

Same frame loop, patching, API and ``[0, 1]`` outputs as PredRNN++ (``dynocc.models.predrnnpp``
module docstring): ``forward(frames (B, T, C, H, W), observed, teacher_forcing_mask
(B, T - 1 - observed) | None = None) -> (B, T - 1, C, H, W)``.

Stack (``L = len(num_hidden)`` layers, at least 2)::

    layer 1      spatiotemporal LSTM (PredRNN ST-LSTM) on the patched frame
    layers 2..L  MIM blocks on the hidden state of the layer below
    spatial memory m zig-zags: layer 1 -> ... -> L at step t, layer L (t) -> layer 1 (t + 1)

A MIM block at layer ``l`` replaces the forget path ``f * c`` of its temporal memory by

    D_t = MIM-N(h^{l-1}_t - h^{l-1}_{t-1})     non-stationary module, ConvLSTM on the difference
    T_t = MIM-S(D_t, c_{t-1})                  stationary module, ConvLSTM with hidden c_{t-1}
    c_t = T_t + i_t * g_t

Both modules are ConvLSTMs with their own cell states and channel-wise peepholes. ``D_0 = 0``
(no difference at the first step, as in the public code).

Differences from the public code, on purpose: every recurrent state, the stationary module's
cell state included, is a local of ``forward`` (the public version keeps it on the module, which
breaks on a smaller last batch) and is not detached between steps; MIM-N of every block reads
the difference of the lower layer's hidden state (the public code cascades the lower MIM-N's
output from layer 3 on); peephole weights are per channel, not per pixel, so any grid size
works. No layer norm.

Default size: 4 layers x 54 hidden channels, filter 5, patch 4, ``in_channels = 2``: 6.89 M
parameters, sized to the paper's 6.8 M.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch
from torch import nn

from dynocc.models import register
from dynocc.models.predrnnpp import (
    FORGET_BIAS,
    PatchRecurrentPredictor,
    _check_hidden,
    _conv,
    count_parameters,
    scheduled_sampling_mask,
    zeros_state,
)


class SpatioTemporalLSTMCell(nn.Module):
    """PredRNN ST-LSTM cell. ``x (B, C_in, h, w)``, ``h, c (B, N, h, w)``, ``m (B, C_m, h, w)``
    -> new ``h, c, m`` (each ``(B, N, h, w)``).

    ``c' = f * c + i * g`` (gates from ``x``, ``h``), ``m' = f' * m + i' * g'`` (gates from
    ``x``, ``m``), ``o`` from ``x``, ``h`` and ``[c', m']``, ``h' = o * tanh(1x1 [c', m'])``.
    """

    def __init__(
        self, in_channels: int, memory_channels: int, num_hidden: int, filter_size: int = 5
    ):
        super().__init__()
        n = num_hidden
        self.conv_x = _conv(in_channels, 7 * n, filter_size)
        self.conv_h = _conv(n, 4 * n, filter_size)
        self.conv_m = _conv(memory_channels, 3 * n, filter_size)
        self.conv_o = _conv(2 * n, n, filter_size)
        self.conv_cell = _conv(2 * n, n, 1)

    def forward(
        self, x: torch.Tensor, h: torch.Tensor, c: torch.Tensor, m: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        i_x, f_x, g_x, i_xm, f_xm, g_xm, o_x = self.conv_x(x).chunk(7, dim=1)
        i_h, f_h, g_h, o_h = self.conv_h(h).chunk(4, dim=1)
        i_m, f_m, g_m = self.conv_m(m).chunk(3, dim=1)

        c_new = torch.sigmoid(f_x + f_h + FORGET_BIAS) * c + torch.sigmoid(i_x + i_h) * torch.tanh(
            g_x + g_h
        )
        m_new = torch.sigmoid(f_xm + f_m + FORGET_BIAS) * m + torch.sigmoid(
            i_xm + i_m
        ) * torch.tanh(g_xm + g_m)
        memory = torch.cat([c_new, m_new], dim=1)
        o = torch.sigmoid(o_x + o_h + self.conv_o(memory))
        return o * torch.tanh(self.conv_cell(memory)), c_new, m_new


class PeepholeConvLSTM(nn.Module):
    """ConvLSTM with channel-wise peepholes, the cell of MIM-N and MIM-S.
    ``x (B, C_in, h, w)``, ``h (B, C_h, h, w)``, ``c (B, N, h, w)`` -> ``h', c'`` (``(B, N, h, w)``).

    ``i, f`` see ``c`` through peepholes, ``o`` sees ``c'``; forget bias 1. ``C_h`` may differ
    from ``N`` only in name: MIM-S passes the block's temporal memory as ``h``.
    """

    def __init__(
        self, in_channels: int, hidden_channels: int, num_hidden: int, filter_size: int = 5
    ):
        super().__init__()
        n = num_hidden
        self.conv_x = _conv(in_channels, 4 * n, filter_size)
        self.conv_h = _conv(hidden_channels, 4 * n, filter_size)
        # Zero-initialised, as in the public code (per pixel there, per channel here).
        self.peephole_i = nn.Parameter(torch.zeros(n, 1, 1))
        self.peephole_f = nn.Parameter(torch.zeros(n, 1, 1))
        self.peephole_o = nn.Parameter(torch.zeros(n, 1, 1))

    def forward(
        self, x: torch.Tensor, h: torch.Tensor, c: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        i_x, g_x, f_x, o_x = self.conv_x(x).chunk(4, dim=1)
        i_h, g_h, f_h, o_h = self.conv_h(h).chunk(4, dim=1)
        i = torch.sigmoid(i_x + i_h + c * self.peephole_i)
        f = torch.sigmoid(f_x + f_h + c * self.peephole_f + FORGET_BIAS)
        c_new = f * c + i * torch.tanh(g_x + g_h)
        o = torch.sigmoid(o_x + o_h + c_new * self.peephole_o)
        return o * torch.tanh(c_new), c_new


class MIMBlock(nn.Module):
    """MIM block. ``x = h^{l-1}_t (B, C_in, h, w)``, ``diff = h^{l-1}_t - h^{l-1}_{t-1}`` or
    ``None`` at the first step, ``state`` = this block's tensors ``h, c, m`` (each
    ``(B, N, h, w)``, ``m`` may have the lower layer's width) and the MIM-N / MIM-S states ->
    new ``h, c, m`` and states.

    Gates: ``i, g`` from ``x`` and ``h`` (temporal), ``i', g', f'`` from ``x`` and ``m``
    (spatial), ``o`` from ``x``, ``h``, ``m``. ``m' = f' * m + i' * g'``;
    ``c' = MIM-S(MIM-N(diff), c) + i * g``; ``h' = o * tanh(1x1 [c', m'])``.
    """

    def __init__(
        self, in_channels: int, memory_channels: int, num_hidden: int, filter_size: int = 5
    ):
        super().__init__()
        n = num_hidden
        self.num_hidden = n
        self.conv_x = _conv(in_channels, 4 * n, filter_size)
        self.conv_h = _conv(n, 3 * n, filter_size)
        self.conv_m = _conv(memory_channels, 4 * n, filter_size)
        self.conv_cell = _conv(2 * n, n, 1)
        self.non_stationary = PeepholeConvLSTM(in_channels, n, n, filter_size)
        self.stationary = PeepholeConvLSTM(n, n, n, filter_size)

    def forward(
        self,
        x: torch.Tensor,
        diff: torch.Tensor | None,
        h: torch.Tensor,
        c: torch.Tensor,
        m: torch.Tensor,
        n_state: tuple[torch.Tensor, torch.Tensor],
        s_cell: torch.Tensor,
    ) -> tuple[
        torch.Tensor, torch.Tensor, torch.Tensor, tuple[torch.Tensor, torch.Tensor], torch.Tensor
    ]:
        i_x, g_x, f_x, o_x = self.conv_x(x).chunk(4, dim=1)
        i_t, g_t, o_t = self.conv_h(h).chunk(3, dim=1)
        i_s, g_s, f_s, o_s = self.conv_m(m).chunk(4, dim=1)

        m_new = torch.sigmoid(f_x + f_s + FORGET_BIAS) * m + torch.sigmoid(i_x + i_s) * torch.tanh(
            g_x + g_s
        )
        if diff is None:
            d = torch.zeros_like(h)
        else:
            d, n_c = self.non_stationary(diff, *n_state)
            n_state = (d, n_c)
        t_mem, s_cell = self.stationary(d, c, s_cell)
        c_new = t_mem + torch.sigmoid(i_x + i_t) * torch.tanh(g_x + g_t)
        o = torch.sigmoid(o_x + o_t + o_s)
        h_new = o * torch.tanh(self.conv_cell(torch.cat([c_new, m_new], dim=1)))
        return h_new, c_new, m_new, n_state, s_cell


@register("predictor_network", "mim")
class MIM(PatchRecurrentPredictor):
    """MIM: an ST-LSTM layer under MIM blocks.

    ``forward(frames (B, T, C, H, W), observed, teacher_forcing_mask (B, T - 1 - observed) |
    None = None) -> (B, T - 1, C, H, W)`` next-frame predictions of frames ``1 .. T - 1`` in
    ``[0, 1]``. ``H, W`` divisible by ``patch_size``.

    Defaults (4 x 54 hidden, filter 5, patch 4) give 6.89 M parameters at ``in_channels = 2``.
    """

    def __init__(
        self,
        in_channels: int = 2,
        num_hidden: Sequence[int] = (54, 54, 54, 54),
        filter_size: int = 5,
        patch_size: int = 4,
        renormalise: bool = False,
        channels_last: bool = True,
    ):
        hidden = _check_hidden(num_hidden, 2)
        super().__init__(in_channels, hidden[-1], patch_size, renormalise, channels_last)
        self.num_hidden = hidden
        self.stlstm = SpatioTemporalLSTMCell(
            self.patch_channels, hidden[-1], hidden[0], filter_size
        )
        self.blocks = nn.ModuleList(
            MIMBlock(hidden[layer - 1], hidden[layer - 1], hidden[layer], filter_size)
            for layer in range(1, len(hidden))
        )
        self.to(memory_format=self.memory_format)

    def init_state(self, x: torch.Tensor) -> dict[str, Any]:
        blocks = self.num_hidden[1:]
        return {
            "h": [zeros_state(x, n) for n in self.num_hidden],
            "c": [zeros_state(x, n) for n in self.num_hidden],
            "m": zeros_state(x, self.num_hidden[-1]),
            "n": [(zeros_state(x, n), zeros_state(x, n)) for n in blocks],
            "s": [zeros_state(x, n) for n in blocks],
            "first": True,
        }

    def step(self, x: torch.Tensor, state: dict[str, Any]) -> tuple[torch.Tensor, dict[str, Any]]:
        h_prev = state["h"]
        h, c, n, s = list(h_prev), list(state["c"]), list(state["n"]), list(state["s"])
        h[0], c[0], m = self.stlstm(x, h_prev[0], c[0], state["m"])
        for layer, block in enumerate(self.blocks, start=1):
            diff = None if state["first"] else h[layer - 1] - h_prev[layer - 1]
            k = layer - 1
            h[layer], c[layer], m, n[k], s[k] = block(
                h[layer - 1], diff, h[layer], c[layer], m, n[k], s[k]
            )
        return h[-1], {"h": h, "c": c, "m": m, "n": n, "s": s, "first": False}


__all__ = [
    "MIM",
    "MIMBlock",
    "PeepholeConvLSTM",
    "SpatioTemporalLSTMCell",
    "count_parameters",
    "scheduled_sampling_mask",
]
