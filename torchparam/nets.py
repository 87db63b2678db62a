"""Networks with a run axis: every weight is ``[R, ...]``, so R runs never share parameters."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import cast

import torch
from torch import Tensor, nn

from torchparam.checks import Choice, integer, number

ACTIVATIONS = {"tanh": torch.tanh, "relu": torch.relu, "elu": nn.functional.elu}
#: Initial weight schemes: ``uniform`` in +-scale/sqrt(in); ``normal`` N(0, (scale/sqrt(in))^2); ``orthogonal``
#: (per run) rows/columns orthonormal, times ``scale``.
INITS = ("uniform", "normal", "orthogonal")
NORMALIZE = ("none", "running")
#: ``plain``: w += c dy/dw; ``normalized``: the same direction, scaled so that the output moves by c
#: to first order (normalised LMS), whatever the size of the gradient.
STEPS = ("plain", "normalized")
#: ``auto``: closed-form steps for linear nets, autograd otherwise; ``autograd``: always autograd.
GRADS = ("auto", "autograd")


def _initial_weight(runs: int, fan_in: int, fan_out: int, scale: float, init: str,
                    generator: torch.Generator | None) -> Tensor:
    """``[R, in, out]`` initial weights of scheme ``init`` (one independent draw per run)."""
    Choice(INITS)("init", init)
    if init == "uniform" or scale == 0:
        return (torch.rand(runs, fan_in, fan_out, generator=generator) * 2 - 1) * (scale / math.sqrt(fan_in))
    if init == "normal":
        return torch.randn(runs, fan_in, fan_out, generator=generator) * (scale / math.sqrt(fan_in))
    a = torch.randn(runs, max(fan_in, fan_out), min(fan_in, fan_out), generator=generator)
    q, r = torch.linalg.qr(a)
    q = q * torch.sign(torch.diagonal(r, dim1=-2, dim2=-1)).unsqueeze(-2)  # a uniform (Haar) draw
    q = q if fan_in >= fan_out else q.transpose(1, 2)
    return q * scale


class RunLinear(nn.Module):
    """An affine layer per run: ``y[r] = x[r] @ weight[r] + bias[r]``.

    Args:
        runs: R.
        in_features, out_features: layer sizes.
        bias: learn a bias term (off for tabular heads: on a constant feature it would double the step).
        init_scale: weights start uniform in ``+-init_scale / sqrt(in_features)``; 0 gives zeros.
        generator: source of the initial weights.
        init: the scheme of the initial weights (see :data:`INITS`).

    >>> layer = RunLinear(runs=3, in_features=2, out_features=4, init_scale=1.0)
    >>> layer(torch.ones(3, 2)).shape, layer.weight.shape
    (torch.Size([3, 4]), torch.Size([3, 2, 4]))
    """

    def __init__(self, runs: int, in_features: int, out_features: int, *, bias: bool = True,
                 init_scale: float = 0.0, generator: torch.Generator | None = None, init: str = "uniform"):
        super().__init__()
        w = _initial_weight(runs, in_features, out_features, init_scale, init, generator)
        self.weight = nn.Parameter(w)
        self.bias = nn.Parameter(torch.zeros(runs, out_features)) if bias else None

    def forward(self, x: Tensor) -> Tensor:
        if self.weight.shape[1] == 1:  # one input feature: a product (the same numbers as bmm, far faster for large R)
            y = x * self.weight[:, 0]
        else:
            y = torch.bmm(x.unsqueeze(1), self.weight).squeeze(1)
        return y + self.bias if self.bias is not None else y

    def ascend_closed_form(self, x: Tensor, coeff: Tensor) -> None:
        """``w += d(sum_r coeff_r . y_r)/dw`` in closed form (the layer is linear in its weights).

        The outer product ``x coeff^T`` is added elementwise: the same numbers as ``baddbmm_``, which
        is slow for the tiny matrices of many runs.
        """
        if self.weight.shape[1] == 1:
            self.weight[:, 0].add_(x * coeff)
        else:
            self.weight.add_(x.unsqueeze(2) * coeff.unsqueeze(1))
        if self.bias is not None:
            self.bias.add_(coeff)

    def ascend_closed_form_at(self, x: Tensor, index: Tensor, value: Tensor) -> None:
        """:meth:`ascend_closed_form` for a coefficient that is ``value`` at ``index`` (both ``[R, M]``), 0 elsewhere.

        Only the weights of those outputs move, by the same numbers; the others are not touched.
        """
        if self.weight.shape[1] == 1:
            self.weight[:, 0].scatter_add_(1, index, x * value)
        else:
            runs, features = x.shape
            self.weight.scatter_add_(2, index.unsqueeze(1).expand(runs, features, -1),
                                     x.unsqueeze(2) * value.unsqueeze(1))
        if self.bias is not None:
            self.bias.scatter_add_(1, index, value)


class RunNet(nn.Module):
    """A per-run MLP (or a single linear layer when ``hidden`` is empty), trained by :meth:`ascend`.

    The paper's updates are not losses for an optimiser but explicit steps ``w <- w + c * dy/dw``
    whose per-run coefficient ``c`` carries the TD error; :meth:`ascend` applies exactly that.

    Args:
        runs: R.
        in_features, out_features: input and output sizes.
        hidden: hidden layer sizes; empty for a linear (tabular on one-hot or constant features) net.
        activation: one of ``tanh``, ``relu``, ``elu``.
        bias: bias terms (default: on for MLPs, off for linear nets).
        init_scale: initial weight scale of the hidden layers (the output layer starts at ``out_init_scale``).
        out_init_scale: initial weight scale of the output layer (0: the net starts at its offset).
        offset: constant added to the output (for example the actor's initial parameters), ``[R, out]``.
        grad: ``"auto"`` uses the closed form for linear nets and autograd otherwise; ``"autograd"`` always autograd.
        generator: source of the initial weights.
        init: scheme of the initial weights of every layer (see :data:`INITS`).
        step: ``"plain"`` (``w += c dy/dw``) or ``"normalized"`` (``w += c dy/dw * |c|^2 / |c dy/dw|^2``, so
            the output moves by c to first order: the learning rate is the fraction of the error corrected,
            as in a table; see :data:`STEPS`).

    >>> net = RunNet(runs=4, in_features=1, out_features=6)
    >>> net(torch.ones(4, 1)).shape
    torch.Size([4, 6])
    """

    offset: Tensor

    def __init__(self, runs: int, in_features: int, out_features: int, *, hidden: Sequence[int] = (),
                 activation: str = "tanh", bias: bool | None = None, init_scale: float = 1.0,
                 out_init_scale: float = 0.0, offset: Tensor | None = None, grad: str = "auto",
                 generator: torch.Generator | None = None, init: str = "uniform", step: str = "plain"):
        super().__init__()
        Choice(STEPS)("step", step)
        self.normalized = step == "normalized"
        Choice(INITS)("init", init)
        Choice(tuple(sorted(ACTIVATIONS)))("activation", activation)
        Choice(GRADS)("grad", grad)
        for i, h in enumerate(hidden):
            integer(f"hidden[{i}]", h, ge=1)
        for name, value in (("runs", runs), ("in_features", in_features), ("out_features", out_features)):
            integer(name, value, ge=1)
        number("init_scale", init_scale, ge=0)
        number("out_init_scale", out_init_scale, ge=0)
        bias = bool(hidden) if bias is None else bias
        sizes = [in_features, *hidden, out_features]
        scales = [init_scale] * len(hidden) + [out_init_scale]
        self.layers = nn.ModuleList(
            RunLinear(runs, a, b, bias=bias, init_scale=s, generator=generator, init=init)
            for a, b, s in zip(sizes[:-1], sizes[1:], scales)
        )
        self.activation_name = activation
        self._act = ACTIVATIONS[activation]
        self.register_buffer("offset", torch.zeros(runs, out_features) if offset is None else offset.clone().float())
        self.closed_form = grad == "auto" and not hidden

    def forward(self, x: Tensor) -> Tensor:
        for i, layer in enumerate(self.layers):
            x = layer(x)
            if i < len(self.layers) - 1:
                x = self._act(x)
        return x + self.offset

    def flat_output(self, x: Tensor) -> Tensor:
        """The ``[R, out]`` output that :meth:`ascend` differentiates (subclasses may reshape ``forward``)."""
        return RunNet.forward(self, x)

    @torch.no_grad()
    def ascend(self, x: Tensor, coeff: Tensor) -> None:
        """Move every run's weights by ``coeff[r] . dy[r]/dw[r]`` (one backward pass serves all runs).

        Args:
            x: ``[R, in]`` inputs at which the outputs ``y`` are evaluated.
            coeff: ``[R, out]`` step coefficients (for example ``alpha * delta`` on one output).
        """
        if self.closed_form and not self.normalized:
            cast(RunLinear, self.layers[0]).ascend_closed_form(x, coeff)
            return
        params: list[Tensor] = [p for p in self.parameters()]
        with torch.enable_grad():
            y = self.flat_output(x)  # the flat [R, out] output, whatever view a subclass gives
            grads: tuple[Tensor, ...] | list[Tensor] = torch.autograd.grad(y, params, grad_outputs=coeff)
        if self.normalized:  # per run: scale |c|^2 / |g|^2, so that dy = g . dw = c to first order
            sq = cast(Tensor, sum(g.reshape(g.shape[0], -1).pow(2).sum(1) for g in grads))  # grads is never empty
            scale = coeff.pow(2).sum(1) / sq.clamp(min=1e-12)
            grads = [g * scale.view(-1, *([1] * (g.ndim - 1))) for g in grads]
        torch._foreach_add_(params, grads)

    @torch.no_grad()
    def ascend_at(self, x: Tensor, index: Tensor, value: Tensor) -> None:
        """:meth:`ascend` with a coefficient that is ``value`` at the outputs ``index`` (both ``[R, M]``), 0 elsewhere.

        A step on a few outputs per run (the executed action's): linear nets move only those outputs'
        weights, without building the dense coefficient.
        """
        if self.closed_form and not self.normalized:
            cast(RunLinear, self.layers[0]).ascend_closed_form_at(x, index, value)
            return
        coeff = torch.zeros(value.shape[0], self.offset.shape[1], dtype=value.dtype, device=value.device)
        self.ascend(x, coeff.scatter_(1, index, value))


class RunNormalizer(nn.Module):
    """Running per-run standardisation of inputs: ``(x - mean) / sqrt(var + eps)``, clipped to ``+-clip``.

    The statistics (Welford's running mean and variance, per run and feature) live in buffers and
    move only in :meth:`update`, so a forward pass never changes them.

    Args:
        runs: R.
        features: input size.
        clip: bound on the standardised values.
        eps: added to the variance.

    >>> norm = RunNormalizer(1, 2)
    >>> norm.update(torch.tensor([[1.0, 10.0]])); norm.update(torch.tensor([[3.0, 30.0]]))
    >>> [round(v, 4) for v in norm(torch.tensor([[3.0, 30.0]]))[0].tolist()]
    [1.0, 1.0]
    """

    count: Tensor
    mean: Tensor
    m2: Tensor

    def __init__(self, runs: int, features: int, *, clip: float = 5.0, eps: float = 1e-5):
        super().__init__()
        number("clip", clip, gt=0, finite=False)  # inf: no clipping
        number("eps", eps, gt=0)
        self.register_buffer("count", torch.zeros(runs, 1))
        self.register_buffer("mean", torch.zeros(runs, features))
        self.register_buffer("m2", torch.zeros(runs, features))
        self.clip, self.eps = clip, eps

    @torch.no_grad()
    def update(self, x: Tensor) -> None:
        """Add a batch ``[R, features]`` (one observation per run) to the statistics."""
        self.count.add_(1)
        delta = x - self.mean
        self.mean.add_(delta / self.count)
        self.m2.add_(delta * (x - self.mean))

    def forward(self, x: Tensor) -> Tensor:
        var = torch.where(self.count > 1, self.m2 / self.count.clamp(min=1), torch.ones_like(self.m2))
        return ((x - self.mean) / torch.sqrt(var + self.eps)).clamp(-self.clip, self.clip)


class QHead(RunNet):
    """Values of the K discrete actions, ``[R, K]``.

    >>> QHead(runs=2, in_features=1, out_features=6)(torch.ones(2, 1)).shape
    torch.Size([2, 6])
    """


class Critic(RunNet):
    """State value ``V(s)``, ``[R]``.

    >>> critic = Critic(runs=2, in_features=1)
    >>> critic.ascend(torch.ones(2, 1), torch.tensor([0.5, -1.0]))   # w += c dV/dw
    >>> critic(torch.ones(2, 1)).tolist()
    [0.5, -1.0]
    """

    def __init__(self, runs: int, in_features: int, **kwargs):
        super().__init__(runs, in_features, 1, **kwargs)

    def forward(self, x: Tensor) -> Tensor:
        return super().forward(x).squeeze(-1)

    def ascend(self, x: Tensor, coeff: Tensor) -> None:
        super().ascend(x, coeff.unsqueeze(-1))


class Actor(RunNet):
    """The current parameters ``theta`` of every discrete action, ``[R, K, P]``.

    With ``bounds=(low, high)`` (each ``[K, P]``) the output is squashed into the bounds,
    ``theta = c + h tanh((y - c) / h)`` with c the middle and h the half-width, so theta stays
    within the action's bounds and equals the raw output y near the middle (``theta_bound="tanh"``
    of the agent); the steps then follow the chain rule through the squash.

    >>> actor = Actor(runs=2, in_features=1, num_actions=3, num_params=1, offset=torch.full((2, 3), 5.0))
    >>> actor(torch.ones(2, 1))[0, :, 0].tolist()
    [5.0, 5.0, 5.0]
    """

    theta_mid: Tensor | None
    theta_half: Tensor | None

    def __init__(self, runs: int, in_features: int, num_actions: int, num_params: int,
                 bounds: tuple[Tensor, Tensor] | None = None, **kwargs):
        super().__init__(runs, in_features, num_actions * num_params, **kwargs)
        self.num_actions, self.num_params = num_actions, num_params
        if bounds is not None:
            low, high = (torch.as_tensor(b, dtype=torch.float32).reshape(-1) for b in bounds)
            self.register_buffer("theta_mid", (low + high) / 2)
            self.register_buffer("theta_half", (high - low) / 2)
            self.closed_form = False
        else:
            self.theta_mid = self.theta_half = None

    def flat_output(self, x: Tensor) -> Tensor:
        y = RunNet.forward(self, x)
        mid, half = self.theta_mid, self.theta_half
        if mid is None or half is None:  # both or neither
            return y
        return mid + half * torch.tanh((y - mid) / half)

    def forward(self, x: Tensor) -> Tensor:
        return self.flat_output(x).view(-1, self.num_actions, self.num_params)

    def ascend(self, x: Tensor, coeff: Tensor) -> None:
        super().ascend(x, coeff.reshape(coeff.shape[0], -1))
