"""PredNet and double-prong PredNet: shapes, Dempster fusion, prediction mode, overfit,
parameter counts."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from dynocc.grids.evidential import dempster_combine
from dynocc.models import build
from dynocc.models.double_prong import DoubleProng, dempster_fuse
from dynocc.models.prednet import PredNet, layer0_error

torch.set_num_threads(1)

B, T, OBS, HW = 2, 6, 2, 32


def _random_masses(*shape: int) -> torch.Tensor:
    """Valid (m_O, m_F) masses ``(*lead, 2, H, W)`` for ``shape = (*lead, H, W)``."""
    m = torch.distributions.Dirichlet(torch.ones(3, dtype=torch.float64)).sample(shape)
    return m[..., :2].movedim(-1, -3).contiguous()


def _moving_squares(batch: int, frames: int, size: int = HW, seed: int = 0):
    """Masses (B, T, 2, H, W) of a 6x6 square moving 2 cells per frame (dynamic) and a fixed
    4x4 block (static) on free ground, with a vacuous (unobserved) top band; mask (B, T, 1,
    H, W) of the moving square."""
    rng = np.random.default_rng(seed)
    masses = np.zeros((batch, frames, 2, size, size), np.float32)
    mask = np.zeros((batch, frames, 1, size, size), np.float32)
    for b in range(batch):
        y, x = rng.integers(6, size - 12, 2)
        vy, vx = rng.choice([-2, 2], 2)
        sy, sx = rng.integers(4, size - 8, 2)
        for t in range(frames):
            masses[b, t, 1] = 0.95
            masses[b, t, :, :3] = 0.0
            masses[b, t, 1, sy : sy + 4, sx : sx + 4] = 0.0
            masses[b, t, 0, sy : sy + 4, sx : sx + 4] = 0.95
            cy, cx = int(np.clip(y + vy * t, 3, size - 6)), int(np.clip(x + vx * t, 0, size - 6))
            masses[b, t, 1, cy : cy + 6, cx : cx + 6] = 0.0
            masses[b, t, 0, cy : cy + 6, cx : cx + 6] = 0.95
            mask[b, t, 0, cy : cy + 6, cx : cx + 6] = 1.0
    return torch.from_numpy(masses), torch.from_numpy(mask)


def _small_prednet(**kwargs) -> PredNet:
    torch.manual_seed(0)
    return PredNet(stack_sizes=(2, 8, 16), **kwargs)


def _small_double_prong(**kwargs) -> DoubleProng:
    torch.manual_seed(0)
    return DoubleProng(static_stack=(2, 8, 16), dynamic_stack=(2, 8), **kwargs)


# --------------------------------------------------------------------------- shapes


def test_prednet_shapes_and_range():
    net = _small_prednet()
    frames, _ = _moving_squares(B, T)
    for observed in (None, OBS):
        out = net(frames, observed=observed)
        assert out["predictions"].shape == (B, T, 2, HW, HW)
        assert out["errors"].shape == (B, T, 3)
        assert layer0_error(out["errors"]).shape == (B, T)
        pred = out["predictions"]
        assert torch.isfinite(pred).all()
        assert pred.min() >= 0.0 and pred.max() <= 1.0


def test_prednet_layer0_clipped_at_one():
    net = _small_prednet()
    with torch.no_grad():
        net.ahat_convs[0].bias.fill_(5.0)  # force ReLU(conv) far above 1
    out = net(torch.rand(1, 3, 2, HW, HW))
    assert torch.allclose(out["predictions"], torch.ones(1, 3, 2, HW, HW))


def test_prednet_rejects_bad_shapes():
    net = _small_prednet()
    with pytest.raises(ValueError):
        net(torch.rand(1, 2, 2, 30, 32))  # not divisible by 2**(L-1) = 4
    with pytest.raises(ValueError):
        net(torch.rand(1, 2, 3, 32, 32))  # wrong channel count


def test_double_prong_shapes_and_registry():
    net = build("predictor_network", "double_prong", static_stack=(2, 8, 16), dynamic_stack=(2, 8))
    assert isinstance(net, DoubleProng)
    assert isinstance(build("predictor_network", "prednet", stack_sizes=(2, 4)), PredNet)
    masses, mask = _moving_squares(B, T)
    for m in (mask, mask[:, :, 0]):  # (B, T, 1, H, W) and (B, T, H, W)
        out = net(masses, m, observed=OBS)
        for key in ("fused", "static", "dynamic"):
            assert out[key].shape == (B, T, 2, HW, HW), key
            assert out[key].min() >= 0.0 and out[key].max() <= 1.0
        assert (out["fused"].sum(dim=2) <= 1.0 + 1e-6).all()
        assert out["errors_static"].shape == (B, T, 3)
        assert out["errors_dynamic"].shape == (B, T, 2)


# --------------------------------------------------------------------------- fusion


def test_dempster_fuse_hand_computed():
    # s = (0.6, 0.2, sOF 0.2), d = (0.3, 0.5, dOF 0.2)
    # K = sO dF + sF dO = 0.30 + 0.06 = 0.36 (the predecessor's minus sign would give 0.24)
    # m_O = (0.18 + 0.2*0.3 + 0.6*0.2) / 0.64 = 0.36 / 0.64 = 0.5625
    # m_F = (0.10 + 0.2*0.5 + 0.2*0.2) / 0.64 = 0.24 / 0.64 = 0.375
    s = torch.tensor([0.6, 0.2], dtype=torch.float64).view(1, 2, 1, 1)
    d = torch.tensor([0.3, 0.5], dtype=torch.float64).view(1, 2, 1, 1)
    fused = dempster_fuse(s, d).flatten()
    assert torch.allclose(fused, torch.tensor([0.5625, 0.375], dtype=torch.float64))
    # commutative
    assert torch.allclose(dempster_fuse(d, s).flatten(), fused)
    # the vacuous mass is neutral
    assert torch.allclose(dempster_fuse(s, torch.zeros_like(s)), s)


def test_dempster_fuse_matches_numpy_reference():
    torch.manual_seed(1)
    s = _random_masses(3, 8, 8)
    d = _random_masses(3, 8, 8)
    # a few certain / conflicting cells
    s[0, :, 0, 0] = torch.tensor([1.0, 0.0])
    d[0, :, 0, 0] = torch.tensor([0.0, 1.0])
    s[0, :, 0, 1] = torch.tensor([1.0, 0.0])
    d[0, :, 0, 1] = torch.tensor([0.3, 0.0])
    fused = dempster_fuse(s, d).numpy()
    for b in range(3):
        ref = dempster_combine(s[b].numpy(), d[b].numpy(), axis=0)
        np.testing.assert_allclose(fused[b], ref, atol=1e-12)
    # float32 and (B, T, 2, H, W) inputs
    fused32 = dempster_fuse(s.float().unsqueeze(1), d.float().unsqueeze(1))
    assert fused32.shape == (3, 1, 2, 8, 8) and fused32.dtype == torch.float32
    np.testing.assert_allclose(fused32[:, 0].numpy(), fused, atol=1e-5)


def test_dempster_fuse_total_conflict_vacuous_and_finite_gradient():
    s = torch.tensor([[1.0, 0.0], [0.6, 0.2]]).view(2, 2, 1, 1).requires_grad_(True)
    d = torch.tensor([[0.0, 1.0], [0.3, 0.5]]).view(2, 2, 1, 1).requires_grad_(True)
    fused = dempster_fuse(s, d)
    assert torch.equal(fused[0].flatten(), torch.zeros(2))
    assert torch.isfinite(fused).all()
    (fused * torch.arange(1.0, 5.0).view(2, 2, 1, 1)).sum().backward()
    assert torch.isfinite(s.grad).all() and torch.isfinite(d.grad).all()
    assert torch.equal(s.grad[0], torch.zeros_like(s.grad[0]))  # constant output there
    assert s.grad[1].abs().sum() > 0


def test_dempster_fuse_invalid_inputs_are_projected():
    # prong outputs are clipped per channel only: m_O + m_F may exceed 1
    s = torch.tensor([0.9, 0.9]).view(1, 2, 1, 1)
    d = torch.tensor([0.2, 0.1]).view(1, 2, 1, 1)
    fused = dempster_fuse(s, d)
    assert torch.isfinite(fused).all()
    assert fused.min() >= 0 and fused.sum() <= 1.0 + 1e-6


# --------------------------------------------------------------------------- prediction mode


@pytest.mark.parametrize("feedback", ["current", "previous"])
def test_prednet_prediction_mode_never_reads_future_frames(feedback):
    net = _small_prednet(feedback=feedback)
    frames, _ = _moving_squares(1, T)
    with torch.no_grad():
        base = net(frames, observed=OBS)["predictions"]
        teacher = net(frames)["predictions"]
        future = frames.clone()
        future[:, OBS:] = torch.rand_like(future[:, OBS:])
        after = net(future, observed=OBS)["predictions"]
        past = frames.clone()
        past[:, OBS - 1] = torch.rand_like(past[:, OBS - 1])
        before = net(past, observed=OBS)["predictions"]
    # ground truth at t >= observed must not leak into any prediction
    assert torch.equal(after, base)
    # frames before `observed` do drive the predictions of the future
    assert (before[:, OBS:] - base[:, OBS:]).abs().max() > 1e-4
    # up to frame `observed` the prediction is the teacher-forced one (frames < t only) ...
    assert torch.allclose(base[:, : OBS + 1], teacher[:, : OBS + 1])
    # ... and after it the fed-back predictions replace the ground truth
    assert (base[:, OBS + 1 :] - teacher[:, OBS + 1 :]).abs().max() > 1e-4


def test_double_prong_prediction_mode_never_reads_future_masks_or_mask():
    net = _small_double_prong()
    masses, mask = _moving_squares(1, T)
    with torch.no_grad():
        base = net(masses, mask, observed=OBS)
        m2, k2 = masses.clone(), mask.clone()
        m2[:, OBS:] = torch.rand_like(m2[:, OBS:]) * 0.5
        k2[:, OBS:] = 1.0 - k2[:, OBS:]
        after = net(m2, k2, observed=OBS)
        m3 = masses.clone()
        m3[:, OBS - 1] = torch.rand_like(m3[:, OBS - 1]) * 0.5
        before = net(m3, mask, observed=OBS)
    for key in ("fused", "static", "dynamic"):
        assert torch.equal(after[key], base[key]), key
        assert (before[key][:, OBS:] - base[key][:, OBS:]).abs().max() > 1e-4, key


# --------------------------------------------------------------------------- overfit


def _fit(net, loss_fn, steps: int = 100) -> tuple[float, float]:
    optimiser = torch.optim.Adam(net.parameters(), lr=1e-3)
    losses = []
    for _ in range(steps):
        optimiser.zero_grad()
        loss = loss_fn()
        loss.backward()
        optimiser.step()
        losses.append(loss.item())
    return losses[0], float(np.mean(losses[-5:]))


def test_prednet_overfits_moving_square():
    net = _small_prednet()
    frames, _ = _moving_squares(2, 5, seed=3)

    def loss_fn():
        pred = net(frames)["predictions"]
        return (pred[:, 1:] - frames[:, 1:]).abs().mean()

    first, last = _fit(net, loss_fn)
    print(f"loss {first:.4f} -> {last:.4f}")
    assert last < 0.5 * first, (first, last)


def test_double_prong_overfits_moving_square():
    net = _small_double_prong()
    masses, mask = _moving_squares(2, 5, seed=4)
    dynamic_target = masses * mask

    def loss_fn():  # the paper's mode-2 loss shape: 10 * full + 1 * dynamic
        out = net(masses, mask)
        full = (out["fused"][:, 1:] - masses[:, 1:]).abs().mean()
        dyn = (out["dynamic"][:, 1:] - dynamic_target[:, 1:]).abs().mean()
        return 10.0 * full + dyn

    first, last = _fit(net, loss_fn)
    print(f"loss {first:.4f} -> {last:.4f}")
    assert last < 0.5 * first, (first, last)


# --------------------------------------------------------------------------- parameter counts


def _prednet_params(stack, filt=3) -> int:
    """Closed form of this implementation's count (R stacks = stacks)."""
    total = 0
    for lay, s in enumerate(stack):
        up = stack[lay + 1] if lay + 1 < len(stack) else 0
        total += (2 * s + s + up) * 4 * s * filt * filt + 4 * s  # ConvLSTM
        total += s * s * filt * filt + s  # Ahat
        if up:
            total += 2 * s * up * filt * filt + up  # A of the next layer
    return total


def test_parameter_counts_against_paper():
    """Parameter counts (3x3 filters everywhere, R stacks = stacks) vs the paper:

    ==========================  ============  =========  ========
    model                       here          paper      ratio
    ==========================  ============  =========  ========
    PredNet (2, 48, 96)         1,603,198     1.2 M      1.34
    dynamic prong (2, 48)         275,518     --         --
    double prong                1,878,716     1.8 M      1.04
    ==========================  ============  =========  ========

    The (2, 48, 96) count equals ``docs/baselines.md`` (1.60 M). The paper's
    1.2 M PredNet baseline is not the static prong's configuration; the double prong at
    the paper's stacks lands within 5 % of its 1.8 M.
    """
    count = lambda m: sum(p.numel() for p in m.parameters())  # noqa: E731
    static = PredNet(stack_sizes=(2, 48, 96))
    double = DoubleProng()
    assert count(static) == _prednet_params((2, 48, 96)) == 1_603_198
    assert count(double.dynamic) == _prednet_params((2, 48)) == 275_518
    assert count(double) == 1_878_716
    assert abs(count(double) / 1.8e6 - 1.0) < 0.10
    # The PredNet baseline of the paper configuration (conf/experiment/paper.yaml) is sized
    # to the paper's 1.2 M: stacks (2, 42, 84).
    baseline = PredNet(stack_sizes=(2, 42, 84))
    assert count(baseline) == _prednet_params((2, 42, 84)) == 1_228_222
    assert abs(count(baseline) / 1.2e6 - 1.0) < 0.10


def test_paper_configuration_sizes_the_predictors_to_the_paper():
    """conf/experiment/paper.yaml builds every predictor within 10 % of the paper's count."""
    from dynocc.config.compose import composed_params
    from dynocc.models import build

    networks = composed_params(["experiment=paper"])["predictor"]["networks"]
    paper = {"double_prong": 1.8e6, "prednet": 1.2e6, "predrnnpp": 1.8e6, "mim": 6.8e6}
    for name, target in paper.items():
        net = build("predictor_network", name, **networks[name])
        assert abs(sum(p.numel() for p in net.parameters()) / target - 1.0) < 0.10, name


def test_double_prong_prediction_mode_backward_is_finite():
    net = _small_double_prong()
    masses, mask = _moving_squares(1, T)
    out = net(masses, mask, observed=OBS)
    loss = (out["fused"][:, 1:] - masses[:, 1:]).abs().mean()
    loss = 10.0 * loss + (out["dynamic"][:, 1:] - (masses * mask)[:, 1:]).abs().mean()
    loss.backward()
    grads = [p.grad for p in net.parameters()]
    assert all(g is not None and torch.isfinite(g).all() for g in grads)
    assert sum(g.abs().sum() for g in grads) > 0


def test_layer0_prediction_starts_active_on_every_channel():
    """The layer-0 prediction bias starts positive, so no output channel starts with its ReLU
    off everywhere (a dead channel gets no gradient and never learns)."""
    from dynocc.models.prednet import AHAT0_INITIAL_BIAS

    for seed in range(5):
        torch.manual_seed(seed)
        net = PredNet(stack_sizes=(2, 16, 32))
        assert torch.all(net.ahat_convs[0].bias == AHAT0_INITIAL_BIAS)
        out = net(torch.zeros(1, 3, 2, 16, 16), observed=None)
        first = out["predictions"][:, 0]  # zero state: the prediction is ReLU(bias)
        assert torch.all(first > 0), seed
