"""PredRNN++ and MIM predictors: shapes, output range, the feedback schedule, sizes, overfitting."""

from __future__ import annotations

import pytest
import torch

from dynocc.models.mim import MIM
from dynocc.models.predrnnpp import PredRNNpp, count_parameters, scheduled_sampling_mask

torch.set_num_threads(1)  # the 2 shared cores

SMALL = {"predrnnpp": (PredRNNpp, (8, 8)), "mim": (MIM, (8, 8, 8))}


def small(name: str, hidden: tuple[int, ...] | None = None, **kwargs) -> torch.nn.Module:
    torch.manual_seed(0)
    cls, default = SMALL[name]
    return cls(num_hidden=hidden or default, filter_size=3, **kwargs)


def frames(batch: int = 2, length: int = 6, size: int = 32, seed: int = 0) -> torch.Tensor:
    generator = torch.Generator().manual_seed(seed)
    return torch.rand(batch, length, 2, size, size, generator=generator)


@pytest.mark.parametrize("name", sorted(SMALL))
def test_shapes_and_range(name):
    net = small(name)
    with torch.no_grad():
        out = net(frames(), observed=2)
    assert out.shape == (2, 5, 2, 32, 32)
    assert torch.isfinite(out).all()
    assert out.min() >= 0.0 and out.max() <= 1.0


@pytest.mark.parametrize("name", sorted(SMALL))
def test_renormalise_keeps_masses_on_the_simplex(name):
    net = small(name, renormalise=True)
    with torch.no_grad():
        out = net(frames(), observed=2)
    assert out.min() >= 0.0
    assert (out.sum(dim=2) <= 1.0 + 1e-6).all()


@pytest.mark.parametrize("name", sorted(SMALL))
def test_other_batch_size_after_a_first_batch(name):
    # Regression for the public MIM defect (stationary-module state kept on the module).
    net = small(name)
    first = frames(batch=3)
    out = net(first, observed=2)
    out.mean().backward()
    with torch.no_grad():
        assert net(frames(batch=1, seed=1), observed=2).shape == (1, 5, 2, 32, 32)
        # A repeated batch gives the same result: nothing carried over between calls.
        assert torch.equal(net(first, observed=2), net(first, observed=2))
        assert torch.allclose(net(first, observed=2), out)


@pytest.mark.parametrize("name", sorted(SMALL))
def test_feedback_uses_own_predictions(name):
    net = small(name).eval()
    base = frames()
    with torch.no_grad():
        reference = net(base, observed=2)
        future = base.clone()
        future[:, 2:] = torch.rand_like(future[:, 2:])
        assert torch.equal(net(future, observed=2), reference)
        past = base.clone()
        past[:, 1] = 1.0 - past[:, 1]
        changed = net(past, observed=2)
    assert torch.equal(changed[:, 0], reference[:, 0])  # step 0 reads frame 0 only
    assert not torch.allclose(changed[:, 1:], reference[:, 1:])


@pytest.mark.parametrize("name", sorted(SMALL))
def test_teacher_forcing_mask_selects_ground_truth(name):
    net = small(name).eval()
    base = frames()
    perturbed = base.clone()
    perturbed[:, 3] = 1.0 - perturbed[:, 3]
    mask = torch.zeros(2, 3, dtype=torch.bool)
    mask[0, 1] = True  # sequence 0 reads ground-truth frame 3 at step 3
    with torch.no_grad():
        a, b = net(base, 2, mask), net(perturbed, 2, mask)
        full = net(base, 5)  # observed = T - 1: full teacher forcing
        all_true = net(base, 2, torch.ones(2, 3, dtype=torch.bool))
    assert torch.equal(a[:, :3], b[:, :3])
    assert not torch.allclose(a[0, 3:], b[0, 3:])
    assert torch.equal(a[1], b[1])
    assert torch.allclose(full, all_true)
    with pytest.raises(ValueError, match="teacher_forcing_mask"):
        net(base, 2, torch.ones(2, 4, dtype=torch.bool))
    with pytest.raises(ValueError, match="observed"):
        net(base, 6)
    with pytest.raises(ValueError, match="divisible"):
        net(torch.rand(1, 3, 2, 30, 32), 1)


@pytest.mark.parametrize("name", sorted(SMALL))
def test_memory_layout_does_not_change_results(name):
    base = frames(batch=1)
    with torch.no_grad():
        fast = small(name)(base, observed=2)
        plain = small(name, channels_last=False)(base, observed=2)
    assert torch.allclose(fast, plain, atol=1e-5)


def test_scheduled_sampling_mask():
    generator = torch.Generator().manual_seed(0)
    mask = scheduled_sampling_mask(64, 10, 0.3, generator)
    assert mask.shape == (64, 10) and mask.dtype == torch.bool
    assert 0.2 < mask.float().mean() < 0.4
    assert scheduled_sampling_mask(2, 3, 1.0).all()
    assert not scheduled_sampling_mask(2, 3, 0.0).any()
    with pytest.raises(ValueError):
        scheduled_sampling_mask(2, 3, 1.5)


@pytest.mark.parametrize(("cls", "target"), [(PredRNNpp, 1.8e6), (MIM, 6.8e6)])
def test_default_parameter_counts_match_paper(cls, target):
    count = count_parameters(cls())
    assert abs(count - target) / target < 0.10, count


def moving_squares(batch: int = 2, length: int = 5, size: int = 32) -> torch.Tensor:
    """Squares (occupied mass 0.9 inside, free mass 0.9 outside) moving 4 cells per frame."""
    seq = torch.zeros(batch, length, 2, size, size)
    seq[:, :, 1] = 0.9
    for b in range(batch):
        for t in range(length):
            y, x = 4 + 4 * b, 2 + 4 * t
            seq[b, t, 0, y : y + 8, x : x + 8] = 0.9
            seq[b, t, 1, y : y + 8, x : x + 8] = 0.0
    return seq


@pytest.mark.parametrize("name", sorted(SMALL))
def test_overfits_moving_squares(name):
    net = small(name, hidden=(16, 16))
    seq = moving_squares()
    optimiser = torch.optim.Adam(net.parameters(), lr=1e-3)
    losses = []
    for _ in range(100):
        loss = torch.nn.functional.mse_loss(net(seq, observed=2), seq[:, 1:])
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
        losses.append(loss.item())
    assert losses[-1] < 0.5 * losses[0], (losses[0], losses[-1])


def test_registered_as_predictors():
    from dynocc.models import available, build

    assert {"mim", "predrnnpp"} <= set(available("predictor_network"))
    assert isinstance(build("predictor_network", "mim", num_hidden=(8, 8)), MIM)
