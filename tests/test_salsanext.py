"""SalsaNext structure, sizes and the model registry."""

from __future__ import annotations

import pytest
import torch
from torch import nn

from dynocc.models import available, build, build_segmenter, register
from dynocc.models.salsanext import SalsaNext, count_parameters, scaled_channels

torch.set_num_threads(1)  # the 2 shared cores: a second thread mostly waits (7x slower under load)


@pytest.mark.parametrize("in_channels", [4, 5, 6, 9])
def test_output_shape_for_several_input_channel_counts(in_channels):
    torch.manual_seed(0)
    net = SalsaNext(in_channels, num_classes=2, width=0.125).eval()
    with torch.no_grad():
        out = net(torch.randn(2, in_channels, 32, 32))
    assert out.shape == (2, 2, 32, 32)
    assert torch.isfinite(out).all()


def test_non_square_input_and_other_class_counts():
    net = SalsaNext(6, num_classes=3, width=0.125).eval()
    with torch.no_grad():
        assert net(torch.randn(1, 6, 32, 64)).shape == (1, 3, 32, 64)


def test_rejects_size_not_divisible_by_16():
    net = SalsaNext(5, width=0.125)
    with pytest.raises(ValueError, match="divisible by 16"):
        net(torch.randn(1, 5, 24, 32))


def test_full_width_parameter_count_matches_paper():
    net = SalsaNext(6, num_classes=2, width=1.0)
    count = count_parameters(net)
    assert abs(count - 6.71e6) / 6.71e6 < 0.02, count
    assert count == 6_711_010  # measured; a change in structure should be deliberate
    net.eval()
    with torch.no_grad():
        assert net(torch.zeros(1, 6, 64, 64)).shape == (1, 2, 64, 64)


def test_width_scales_every_channel_count_to_multiples_of_four():
    assert [scaled_channels(c, 0.125) for c in (32, 64, 128, 256)] == [4, 8, 16, 32]
    assert scaled_channels(32, 0.01) == 4
    net = SalsaNext(6, width=0.3)
    for module in net.modules():
        if isinstance(module, nn.Conv2d) and module is not net.head and module.in_channels != 6:
            assert module.out_channels % 4 == 0
    assert count_parameters(SalsaNext(6, width=0.25)) < count_parameters(SalsaNext(6, width=0.5))


def test_structure_follows_the_reference():
    net = SalsaNext(6, width=1.0, dropout=0.2)
    assert len(net.context) == 3
    assert [net.down1.pool is not None, net.down5.pool is None] == [True, True]
    assert isinstance(net.down1.dropout, nn.Identity)
    assert all(
        isinstance(b.dropout, nn.Dropout2d) for b in (net.down2, net.down3, net.down4, net.down5)
    )
    assert isinstance(net.up4.dropout_out, nn.Identity)
    assert isinstance(net.up1.dropout_out, nn.Dropout2d)
    assert [b.stack.fuse[0].out_channels for b in (net.up1, net.up2, net.up3, net.up4)] == [
        128,
        128,
        64,
        32,
    ]
    no_dropout = SalsaNext(6, width=0.125, dropout=0.0)
    assert not any(isinstance(m, nn.Dropout2d) for m in no_dropout.modules())


def test_gradient_reaches_every_parameter():
    torch.manual_seed(0)
    net = SalsaNext(5, width=0.125, dropout=0.0)
    net(torch.randn(2, 5, 32, 32)).square().mean().backward()
    for name, parameter in net.named_parameters():
        assert parameter.grad is not None and torch.isfinite(parameter.grad).all(), name


def test_registry_builds_by_kind_and_name():
    assert "salsanext" in available("segmenter_network")
    assert isinstance(build_segmenter("salsanext", in_channels=5, width=0.125), SalsaNext)
    assert isinstance(
        build("segmenter_network", "salsanext", in_channels=5, width=0.125), SalsaNext
    )
    with pytest.raises(KeyError, match="no segmenter_network named"):
        build("segmenter_network", "nope")

    @register("test-kind", "identity")
    class Identity(nn.Module):
        pass

    assert isinstance(build("test-kind", "identity"), Identity)
    with pytest.raises(ValueError, match="already registered"):
        register("test-kind", "identity")(nn.Linear)
