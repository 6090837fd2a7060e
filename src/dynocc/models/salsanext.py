"""SalsaNext (Cortinhal et al. 2020) for bird's-eye-view grids, written after the public
SalsaNext / LiDAR-MOS structure (see ``docs/baselines.md``, "SalsaNext").

Layout at ``width=1`` (channels; ``H x W`` the input size, divisible by 16)::

    3 x ResContextBlock          C_in -> 32 -> 32 -> 32        H   x W
    ResBlock 1 (no dropout)      32 -> 64,   pool              H/2 (skip 1 at H)
    ResBlock 2                   64 -> 128,  pool              H/4 (skip 2 at H/2)
    ResBlock 3                   128 -> 256, pool              H/8 (skip 3 at H/4)
    ResBlock 4                   256 -> 256, pool              H/16 (skip 4 at H/8)
    ResBlock 5 (no pool)         256 -> 256                    H/16
    UpBlock 1..4                 256 -> 128 -> 128 -> 64 -> 32 back to H
    1x1 head                     32 -> num_classes

Details kept from the public code: every conv is followed by LeakyReLU, then BatchNorm,
except the 1x1 shortcut convs (LeakyReLU only, no BatchNorm); the skip a pooled ResBlock
returns is taken before its dropout and pooling; ResBlock 1 and the last UpBlock's output have
no dropout. Differences: the network returns logits (the public code applies softmax inside
``forward``; losses here take logits), and ``width`` scales every channel count for small
CPU models.
"""

from __future__ import annotations

import torch
from torch import nn

from dynocc.models import count_parameters, register


def scaled_channels(channels: int, width: float, multiple: int = 4) -> int:
    """``channels * width`` rounded to the nearest multiple of ``multiple`` (at least one).

    Multiples of 4 keep every decoder input divisible by 4, as ``PixelShuffle(2)`` needs.
    """
    return max(multiple, int(round(channels * width / multiple)) * multiple)


def _conv_act_bn(conv: nn.Conv2d) -> nn.Sequential:
    return nn.Sequential(conv, nn.LeakyReLU(), nn.BatchNorm2d(conv.out_channels))


def _shortcut(in_channels: int, out_channels: int) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(in_channels, out_channels, kernel_size=1), nn.LeakyReLU())


class ResContextBlock(nn.Module):
    """1x1 shortcut, then 3x3 and 3x3 dilation-2 convs, residual add. ``(B, C_in, H, W) ->
    (B, C_out, H, W)``."""

    def __init__(self, in_channels: int, out_channels: int):
        super().__init__()
        self.shortcut = _shortcut(in_channels, out_channels)
        self.conv1 = _conv_act_bn(nn.Conv2d(out_channels, out_channels, 3, padding=1))
        self.conv2 = _conv_act_bn(nn.Conv2d(out_channels, out_channels, 3, dilation=2, padding=2))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        shortcut = self.shortcut(x)
        return shortcut + self.conv2(self.conv1(shortcut))


class DilatedStack(nn.Module):
    """Serial 3x3, 3x3 dilation-2 and 2x2 dilation-2 convs; their three outputs are
    concatenated and fused by a 1x1 conv. ``(B, C_in, H, W) -> (B, C_out, H, W)``."""

    def __init__(self, in_channels: int, out_channels: int):
        super().__init__()
        self.conv1 = _conv_act_bn(nn.Conv2d(in_channels, out_channels, 3, padding=1))
        self.conv2 = _conv_act_bn(nn.Conv2d(out_channels, out_channels, 3, dilation=2, padding=2))
        # 2x2 kernel, dilation 2, padding 1: effective size 3, so H and W are kept.
        self.conv3 = _conv_act_bn(nn.Conv2d(out_channels, out_channels, 2, dilation=2, padding=1))
        self.fuse = _conv_act_bn(nn.Conv2d(3 * out_channels, out_channels, 1))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        a = self.conv1(x)
        b = self.conv2(a)
        c = self.conv3(b)
        return self.fuse(torch.cat((a, b, c), dim=1))


class ResBlock(nn.Module):
    """Encoder block: 1x1 shortcut + :class:`DilatedStack`, residual add, optional
    ``Dropout2d`` and 3x3 stride-2 average pooling.

    ``forward``: ``(B, C_in, H, W)`` -> ``(pooled (B, C_out, H/2, W/2), skip (B, C_out, H, W))``
    when ``pool``, else ``(B, C_out, H, W)``.
    """

    def __init__(self, in_channels: int, out_channels: int, dropout: float, pool: bool, drop: bool):
        super().__init__()
        self.shortcut = _shortcut(in_channels, out_channels)
        self.stack = DilatedStack(in_channels, out_channels)
        self.dropout = nn.Dropout2d(dropout) if drop and dropout > 0 else nn.Identity()
        self.pool = nn.AvgPool2d(kernel_size=3, stride=2, padding=1) if pool else None

    def forward(self, x: torch.Tensor):
        skip = self.shortcut(x) + self.stack(x)
        out = self.dropout(skip)
        if self.pool is None:
            return out
        return self.pool(out), skip


class UpBlock(nn.Module):
    """Decoder block: ``PixelShuffle(2)``, dropout, concat skip, dropout, :class:`DilatedStack`,
    optional dropout. ``(B, C_in, H, W), skip (B, C_skip, 2H, 2W) -> (B, C_out, 2H, 2W)``."""

    def __init__(
        self,
        in_channels: int,
        skip_channels: int,
        out_channels: int,
        dropout: float,
        drop_out: bool,
    ):
        super().__init__()
        if in_channels % 4:
            raise ValueError(f"UpBlock input channels must be divisible by 4, got {in_channels}")
        self.shuffle = nn.PixelShuffle(2)
        make_dropout = (lambda: nn.Dropout2d(dropout)) if dropout > 0 else nn.Identity
        self.dropout_up = make_dropout()
        self.dropout_cat = make_dropout()
        self.stack = DilatedStack(in_channels // 4 + skip_channels, out_channels)
        self.dropout_out = make_dropout() if drop_out else nn.Identity()

    def forward(self, x: torch.Tensor, skip: torch.Tensor) -> torch.Tensor:
        up = self.dropout_up(self.shuffle(x))
        joined = self.dropout_cat(torch.cat((up, skip), dim=1))
        return self.dropout_out(self.stack(joined))


@register("segmenter_network", "salsanext")
class SalsaNext(nn.Module):
    """SalsaNext segmenter: ``(B, in_channels, H, W)`` float -> ``(B, num_classes, H, W)``
    logits. ``H`` and ``W`` must be divisible by 16 (four 2x poolings).

    Args:
        in_channels: input channels (SGM one-hot 4 + one per RGM offset).
        num_classes: output classes (2: static, dynamic).
        width: multiplies every channel count (rounded to multiples of 4); 1.0 is the paper's
            network (6.71 M parameters with 6 input channels).
        dropout: ``Dropout2d`` probability (0 disables every dropout layer).
    """

    def __init__(
        self, in_channels: int, num_classes: int = 2, width: float = 1.0, dropout: float = 0.2
    ):
        super().__init__()
        self.in_channels = in_channels
        self.num_classes = num_classes
        c32, c64, c128, c256 = (scaled_channels(c, width) for c in (32, 64, 128, 256))
        self.context = nn.Sequential(
            ResContextBlock(in_channels, c32), ResContextBlock(c32, c32), ResContextBlock(c32, c32)
        )
        self.down1 = ResBlock(c32, c64, dropout, pool=True, drop=False)
        self.down2 = ResBlock(c64, c128, dropout, pool=True, drop=True)
        self.down3 = ResBlock(c128, c256, dropout, pool=True, drop=True)
        self.down4 = ResBlock(c256, c256, dropout, pool=True, drop=True)
        self.down5 = ResBlock(c256, c256, dropout, pool=False, drop=True)
        self.up1 = UpBlock(c256, c256, c128, dropout, drop_out=True)
        self.up2 = UpBlock(c128, c256, c128, dropout, drop_out=True)
        self.up3 = UpBlock(c128, c128, c64, dropout, drop_out=True)
        self.up4 = UpBlock(c64, c64, c32, dropout, drop_out=False)
        self.head = nn.Conv2d(c32, num_classes, kernel_size=1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h, w = x.shape[-2:]
        if h % 16 or w % 16:
            raise ValueError(f"SalsaNext needs H and W divisible by 16, got {h} x {w}")
        x = self.context(x)
        x, skip1 = self.down1(x)
        x, skip2 = self.down2(x)
        x, skip3 = self.down3(x)
        x, skip4 = self.down4(x)
        x = self.down5(x)
        x = self.up1(x, skip4)
        x = self.up2(x, skip3)
        x = self.up3(x, skip2)
        x = self.up4(x, skip1)
        return self.head(x)


__all__ = ["SalsaNext", "count_parameters", "scaled_channels"]
