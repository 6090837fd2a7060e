"""PredNet (Lotter, Kreiman & Cox, ICLR 2017) for evidential grids ``(m_O, m_F)``.

Cell structure: ``docs/method.md``, "Double-prong prediction"; sizes: ``docs/baselines.md``,
"PredNet".

Recurrence, per time step ``t`` and layer ``l = 0 .. L-1`` (``s_l = stack_sizes[l]``,
``r_l = r_stack_sizes[l]``; spatial size ``H / 2**l``)::

    top-down, l = L-1 .. 0:
        R_l(t), C_l(t) = ConvLSTM([E_l(t-1), R_l(t-1), up2(R_{l+1}(t))], C_l(t-1))
                         (no up2 term at the top layer; gates i, f, o hard-sigmoid,
                          candidate tanh, R = o * tanh(C))
    bottom-up, l = 0 .. L-1:
        Ahat_l(t) = ReLU(conv(R_l(t)))            (layer 0 also clipped at 1)
        A_0(t)    = frame t                        (or, in prediction mode, see below)
        E_l(t)    = [ReLU(Ahat_l - A_l), ReLU(A_l - Ahat_l)]      2 s_l channels
        A_{l+1}(t) = maxpool2x2(ReLU(conv(E_l(t))))

All states (R, C, E) start at zero, so ``Ahat_0(t)`` depends on frames ``0 .. t-1`` only:
it is **the prediction of frame t** from the frames before it, and ``Ahat_0(0)`` is the
output of the zero state (a learnt constant-ish map, usually excluded from losses with
time weight 0).

Prediction mode (``observed = k``): for ``t >= k`` the ground-truth frame is never read;
the model's own prediction of that frame, ``Ahat_0(t)``, is fed in as ``A_0(t)``
(``feedback="current"``, the default). Then ``E_0(t) = 0`` exactly: the model "assumes its
prediction came true" and runs free on its recurrent state. ``feedback="previous"``
reproduces Lotter's public Keras code instead, which feeds the previous step's output
``Ahat_0(t-1)`` (the prediction of frame ``t-1``) as ``A_0(t)``: a one-frame lag, kept only
to compare with the predecessors.

Sizes: ``stack_sizes[0]`` is the number of input channels (2 for ``(m_O, m_F)``);
``r_stack_sizes`` defaults to ``stack_sizes``. With ``stack_sizes=(2, 48, 96)`` and 3x3
filters everywhere the network has 1,603,198 parameters (the paper quotes 1.2 M for its
PredNet baseline; see ``tests/test_prednet.py``).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import nn

from dynocc.models import register


def hard_sigmoid(x: torch.Tensor) -> torch.Tensor:
    """Keras' ``hard_sigmoid``: ``clip(0.2 x + 0.5, 0, 1)`` (torch's has slope 1/6)."""
    return torch.clamp(0.2 * x + 0.5, 0.0, 1.0)


class ConvLSTMCell(nn.Module):
    """ConvLSTM cell with hard-sigmoid gates and tanh candidate / output.

    One convolution computes the four gate pre-activations (same parameter count as four
    separate convolutions). ``forward(x (B, C_in, H, W), c (B, C_hid, H, W)) -> (r, c)``.
    """

    def __init__(self, in_channels: int, hidden_channels: int, kernel_size: int = 3):
        super().__init__()
        self.hidden_channels = hidden_channels
        self.conv = nn.Conv2d(
            in_channels, 4 * hidden_channels, kernel_size, padding=kernel_size // 2
        )

    def forward(self, x: torch.Tensor, c: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        i, f, o, g = torch.chunk(self.conv(x), 4, dim=1)
        c = hard_sigmoid(f) * c + hard_sigmoid(i) * torch.tanh(g)
        r = hard_sigmoid(o) * torch.tanh(c)
        return r, c


AHAT0_INITIAL_BIAS = 0.1


def _conv(in_channels: int, out_channels: int, kernel_size: int) -> nn.Conv2d:
    return nn.Conv2d(in_channels, out_channels, kernel_size, padding=kernel_size // 2)


@register("predictor_network", "prednet")
class PredNet(nn.Module):
    """PredNet over sequences ``(B, T, C, H, W)``; see the module docstring for the
    recurrence and the meaning of "the prediction at t".

    Args:
        in_channels: input channels; must equal ``stack_sizes[0]`` (kept as an explicit
            argument so configs can name it).
        stack_sizes: channels of ``A_l`` / ``Ahat_l`` per layer; ``L = len(stack_sizes)``.
        r_stack_sizes: channels of ``R_l``; default ``stack_sizes``.
        a_filter, ahat_filter, r_filter: kernel sizes of the ``A`` (E -> next A),
            ``Ahat`` (R -> Ahat) and ConvLSTM convolutions.
        clip_output: clip ``Ahat_0`` at 1 (inputs are masses / probabilities in [0, 1]).
        feedback: prediction-mode input, ``"current"`` (``A_0(t) = Ahat_0(t)``, default)
            or ``"previous"`` (``A_0(t) = Ahat_0(t-1)``, Lotter's Keras code).
    """

    def __init__(
        self,
        in_channels: int = 2,
        stack_sizes: Sequence[int] = (2, 48, 96),
        r_stack_sizes: Sequence[int] | None = None,
        a_filter: int = 3,
        ahat_filter: int = 3,
        r_filter: int = 3,
        clip_output: bool = True,
        feedback: str = "current",
    ):
        super().__init__()
        stack_sizes = tuple(int(s) for s in stack_sizes)
        r_stack_sizes = (
            stack_sizes if r_stack_sizes is None else tuple(int(s) for s in r_stack_sizes)
        )
        if stack_sizes[0] != in_channels:
            raise ValueError(
                f"stack_sizes[0] = {stack_sizes[0]} must equal in_channels = {in_channels}"
            )
        if len(r_stack_sizes) != len(stack_sizes):
            raise ValueError("r_stack_sizes and stack_sizes must have the same length")
        if feedback not in ("current", "previous"):
            raise ValueError(f"feedback must be 'current' or 'previous', got {feedback!r}")
        self.in_channels = in_channels
        self.stack_sizes = stack_sizes
        self.r_stack_sizes = r_stack_sizes
        self.num_layers = len(stack_sizes)
        self.clip_output = clip_output
        self.feedback = feedback

        L = self.num_layers
        self.cells = nn.ModuleList()
        for lay in range(L):
            in_ch = 2 * stack_sizes[lay] + r_stack_sizes[lay]
            if lay < L - 1:
                in_ch += r_stack_sizes[lay + 1]
            self.cells.append(ConvLSTMCell(in_ch, r_stack_sizes[lay], r_filter))
        self.ahat_convs = nn.ModuleList(
            _conv(r_stack_sizes[lay], stack_sizes[lay], ahat_filter) for lay in range(L)
        )
        # The layer-0 prediction is ReLU(conv(R_0)) with R_0 in (-1, 1) and small weights: a
        # negative initial bias leaves that output channel's ReLU off on every cell, with no
        # gradient to turn it on (seen on the demo data: the free-mass channel never learned
        # in 3 of 3 seeds). A small positive bias starts every prediction unit active.
        nn.init.constant_(self.ahat_convs[0].bias, AHAT0_INITIAL_BIAS)
        self.a_convs = nn.ModuleList(
            _conv(2 * stack_sizes[lay], stack_sizes[lay + 1], a_filter) for lay in range(L - 1)
        )

    def _check(self, frames: torch.Tensor) -> None:
        if frames.ndim != 5 or frames.shape[2] != self.in_channels:
            raise ValueError(
                f"frames must be (B, T, {self.in_channels}, H, W), got {tuple(frames.shape)}"
            )
        factor = 2 ** (self.num_layers - 1)
        if frames.shape[-2] % factor or frames.shape[-1] % factor:
            raise ValueError(
                f"H and W must be divisible by {factor}, got {tuple(frames.shape[-2:])}"
            )

    def forward(self, frames: torch.Tensor, observed: int | None = None) -> dict[str, torch.Tensor]:
        """Run the recurrence over ``frames (B, T, C, H, W)``.

        Args:
            frames: input sequence; only frames ``t < observed`` are read when ``observed``
                is given.
            observed: number of observed frames ``k``; for ``t >= k`` the model's own
                prediction is fed back (prediction mode). None: teacher forcing on all T.

        Returns:
            ``predictions (B, T, C, H, W)``: ``Ahat_0(t)``, the prediction of frame t from
            the frames (or fed-back predictions) before t; in [0, 1] with ``clip_output``.
            ``errors (B, T, L)``: mean over channels and cells of ``E_l(t)`` per layer
            (``errors[..., 0]`` is the layer-0 error of Lotter's ``L_0`` training). For
            ``t >= observed`` these are errors against the fed-back input, so layer 0 is
            exactly 0 with ``feedback="current"``: losses in prediction mode must compare
            ``predictions`` with the targets instead.
        """
        self._check(frames)
        B, T, _, H, W = frames.shape
        L = self.num_layers
        k = T if observed is None else int(observed)
        if k < 0:
            raise ValueError(f"observed must be >= 0, got {observed}")

        def zeros(channels: int, lay: int) -> torch.Tensor:
            return frames.new_zeros(B, channels, H >> lay, W >> lay)

        r = [zeros(self.r_stack_sizes[lay], lay) for lay in range(L)]
        c = [zeros(self.r_stack_sizes[lay], lay) for lay in range(L)]
        e = [zeros(2 * self.stack_sizes[lay], lay) for lay in range(L)]
        prev_prediction = zeros(self.in_channels, 0)
        predictions, errors = [], []
        for t in range(T):
            r_up = None
            for lay in reversed(range(L)):
                inputs = [e[lay], r[lay]] if r_up is None else [e[lay], r[lay], r_up]
                r[lay], c[lay] = self.cells[lay](torch.cat(inputs, dim=1), c[lay])
                if lay > 0:
                    r_up = F.interpolate(r[lay], scale_factor=2, mode="nearest")
            layer_errors = []
            a = None
            for lay in range(L):
                ahat = F.relu(self.ahat_convs[lay](r[lay]))
                if lay == 0:
                    if self.clip_output:
                        ahat = torch.clamp(ahat, max=1.0)
                    frame_prediction = ahat
                    if t < k:
                        a = frames[:, t]
                    elif self.feedback == "current":
                        a = ahat
                    else:
                        a = prev_prediction
                e[lay] = torch.cat([F.relu(ahat - a), F.relu(a - ahat)], dim=1)
                layer_errors.append(e[lay].mean(dim=(1, 2, 3)))
                if lay < L - 1:
                    a = F.max_pool2d(F.relu(self.a_convs[lay](e[lay])), 2)
            prev_prediction = frame_prediction
            predictions.append(frame_prediction)
            errors.append(torch.stack(layer_errors, dim=1))
        return {
            "predictions": torch.stack(predictions, dim=1),
            "errors": torch.stack(errors, dim=1),
        }


def layer0_error(errors: torch.Tensor) -> torch.Tensor:
    """``(B, T)`` layer-0 error from the ``errors (B, T, L)`` output of :class:`PredNet`."""
    return errors[..., 0]


__all__ = ["ConvLSTMCell", "PredNet", "hard_sigmoid", "layer0_error"]
