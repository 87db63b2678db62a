"""Networks with a run axis: every weight is ``[R, ...]``, so R runs never share parameters."""

from __future__ import annotations

import math
from typing import Sequence

import torch
from torch import Tensor, nn

ACTIVATIONS = {"tanh": torch.tanh, "relu": torch.relu, "elu": nn.functional.elu}


class RunLinear(nn.Module):
    """An affine layer per run: ``y[r] = x[r] @ weight[r] + bias[r]``.

    Args:
        runs: R.
        in_features, out_features: layer sizes.
        bias: learn a bias term (off for tabular heads: on a constant feature it would double the step).
        init_scale: weights start uniform in ``+-init_scale / sqrt(in_features)``; 0 gives zeros.
        generator: source of the initial weights.
    """

    def __init__(self, runs: int, in_features: int, out_features: int, *, bias: bool = True,
                 init_scale: float = 0.0, generator: torch.Generator | None = None):
        super().__init__()
        bound = init_scale / math.sqrt(in_features)
        w = (torch.rand(runs, in_features, out_features, generator=generator) * 2 - 1) * bound
        self.weight = nn.Parameter(w)
        self.bias = nn.Parameter(torch.zeros(runs, out_features)) if bias else None

    def forward(self, x: Tensor) -> Tensor:
        y = torch.bmm(x.unsqueeze(1), self.weight).squeeze(1)
        return y + self.bias if self.bias is not None else y

    def ascend_closed_form(self, x: Tensor, coeff: Tensor) -> None:
        """``w += d(sum_r coeff_r . y_r)/dw`` in closed form (the layer is linear in its weights)."""
        self.weight.baddbmm_(x.unsqueeze(2), coeff.unsqueeze(1))
        if self.bias is not None:
            self.bias.add_(coeff)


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

    >>> net = RunNet(runs=4, in_features=1, out_features=6)
    >>> net(torch.ones(4, 1)).shape
    torch.Size([4, 6])
    """

    def __init__(self, runs: int, in_features: int, out_features: int, *, hidden: Sequence[int] = (),
                 activation: str = "tanh", bias: bool | None = None, init_scale: float = 1.0,
                 out_init_scale: float = 0.0, offset: Tensor | None = None, grad: str = "auto",
                 generator: torch.Generator | None = None):
        super().__init__()
        if activation not in ACTIVATIONS:
            raise ValueError(f"activation must be one of {sorted(ACTIVATIONS)}, got {activation!r}")
        if grad not in ("auto", "autograd"):
            raise ValueError(f"grad must be 'auto' or 'autograd', got {grad!r}")
        if any(h < 1 for h in hidden):
            raise ValueError(f"hidden sizes must be positive, got {list(hidden)}")
        bias = bool(hidden) if bias is None else bias
        sizes = [in_features, *hidden, out_features]
        scales = [init_scale] * len(hidden) + [out_init_scale]
        self.layers = nn.ModuleList(
            RunLinear(runs, a, b, bias=bias, init_scale=s, generator=generator)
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

    @torch.no_grad()
    def ascend(self, x: Tensor, coeff: Tensor) -> None:
        """Move every run's weights by ``coeff[r] . dy[r]/dw[r]`` (one backward pass serves all runs).

        Args:
            x: ``[R, in]`` inputs at which the outputs ``y`` are evaluated.
            coeff: ``[R, out]`` step coefficients (for example ``alpha * delta`` on one output).
        """
        if self.closed_form:
            self.layers[0].ascend_closed_form(x, coeff)
            return
        params = [p for p in self.parameters()]
        with torch.enable_grad():
            y = RunNet.forward(self, x)  # the flat [R, out] output, whatever view a subclass gives
            grads = torch.autograd.grad(y, params, grad_outputs=coeff)
        torch._foreach_add_(params, grads)


class QHead(RunNet):
    """Values of the K discrete actions, ``[R, K]``."""


class Critic(RunNet):
    """State value ``V(s)``, ``[R]``."""

    def __init__(self, runs: int, in_features: int, **kwargs):
        super().__init__(runs, in_features, 1, **kwargs)

    def forward(self, x: Tensor) -> Tensor:
        return super().forward(x).squeeze(-1)

    def ascend(self, x: Tensor, coeff: Tensor) -> None:
        super().ascend(x, coeff.unsqueeze(-1))


class Actor(RunNet):
    """The current parameters ``theta`` of every discrete action, ``[R, K, P]``."""

    def __init__(self, runs: int, in_features: int, num_actions: int, num_params: int, **kwargs):
        super().__init__(runs, in_features, num_actions * num_params, **kwargs)
        self.num_actions, self.num_params = num_actions, num_params

    def forward(self, x: Tensor) -> Tensor:
        return super().forward(x).view(-1, self.num_actions, self.num_params)

    def ascend(self, x: Tensor, coeff: Tensor) -> None:
        super().ascend(x, coeff.reshape(coeff.shape[0], -1))
