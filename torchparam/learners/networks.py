"""Batched per-run networks for replay learners: inputs ``[R, B, in]``, every weight ``[R, ...]``.

:mod:`torchparam.nets` holds the one-transition networks of the online agent (inputs ``[R, in]``);
learners that train on minibatches need a batch axis as well, and the layers here add it, one
``baddbmm`` per layer for all runs. Nothing is shared between runs: the gradient of a sum of
per-run losses is every run's own gradient.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import Tensor, nn

from torchparam.checks import choice, integer, number
from torchparam.errors import ConfigError

#: Initial weights: ``kaiming`` N(0, 2 / fan_in) (He et al. 2015, for ReLU, MP-DQN's hidden layers);
#: ``torch`` U(+-1 / sqrt(fan_in)) (``nn.Linear``'s default, MP-DQN's Q output layer); ``normal`` N(0, std^2);
#: ``zeros``.
INITS = ("kaiming", "torch", "normal", "zeros")
#: Activations, applied in place: to pre-activations that nothing else reads (autograd keeps what their backward
#: needs).
ACTIVATIONS = {"relu": torch.relu_, "leaky_relu": nn.functional.leaky_relu_, "tanh": torch.tanh_}


def _weight(runs: int, fan_in: int, fan_out: int, init: str, std: float, generator: torch.Generator | None,
            scale_fan_in: int | None = None) -> Tensor:
    scale_in = scale_fan_in or fan_in
    if init == "kaiming":
        return torch.randn(runs, fan_in, fan_out, generator=generator) * math.sqrt(2.0 / scale_in)
    if init == "torch":
        return (torch.rand(runs, fan_in, fan_out, generator=generator) * 2 - 1) / math.sqrt(scale_in)
    if init == "normal":
        return torch.randn(runs, fan_in, fan_out, generator=generator) * std
    return torch.zeros(runs, fan_in, fan_out)


class BatchedLinear(nn.Module):
    """An affine layer per run over a batch: ``y[r] = x[r] @ weight[r] + bias[r]`` for ``x [R, B, in]``.

    Args:
        runs: R.
        in_features, out_features: layer sizes.
        init: initial weights (see :data:`INITS`); biases start at 0.
        std: the standard deviation of ``init="normal"``.
        bias: learn a bias (starts at 0).
        fan_in: the fan-in that scales ``kaiming`` and ``torch`` inits (default ``in_features``; a layer
            that is one block of a wider one gives the wider one's).
        generator: source of the initial weights (one independent draw per run).

    >>> BatchedLinear(2, 3, 4)(torch.ones(2, 5, 3)).shape
    torch.Size([2, 5, 4])
    """

    def __init__(self, runs: int, in_features: int, out_features: int, *, init: str = "kaiming", std: float = 0.0,
                 bias: bool = True, fan_in: int | None = None, generator: torch.Generator | None = None):
        super().__init__()
        choice("init", init, INITS)
        self.weight = nn.Parameter(_weight(runs, in_features, out_features, init, std, generator, fan_in))
        self.bias = nn.Parameter(torch.zeros(runs, out_features)) if bias else None

    def forward(self, x: Tensor) -> Tensor:
        if self.bias is None:
            return torch.bmm(x, self.weight)
        return torch.baddbmm(self.bias.unsqueeze(1), x, self.weight)


def layer_sizes(key: str, sizes: Sequence[int], ge: int = 1) -> list[int]:
    """``sizes`` as a list of integers >= ``ge``; a bad entry is named ``key[i]``."""
    if isinstance(sizes, (str, bytes)) or not isinstance(sizes, Sequence):
        raise ConfigError(f"{key} must be a list of integers, got {sizes!r}")
    sizes = list(sizes)
    for i, h in enumerate(sizes):
        integer(f"{key}[{i}]", h, ge=ge)
    return sizes


class MultiPassQ(nn.Module):
    """Q(s, k, x_k) of every discrete action k, evaluated in K passes (Bester, James & Konidaris 2019).

    P-DQN's Q-network (Xiong et al. 2018) takes the state and *all* actions' parameters, so the
    value of action k also depends on the parameters of the others. MP-DQN (``agents/pdqn_multipass.py``)
    runs the network K times: pass k sees the state and x_k only, the other parameters zeroed, and
    the k-th output of pass k is Q(s, k, x_k). Here the K passes are one batched evaluation and the
    output of pass k is read at k only; the numbers are those of K separate evaluations of the same
    network (up to rounding). In :meth:`forward` (a minibatch, K passes per state) the first layer is one
    ``bmm`` on ``[s, x, 1]`` and the activations are applied in place. :meth:`candidates` (many
    parameter vectors per state: an actor's search) computes the state's part once per state instead,
    which is where that pays (docs/PERFORMANCE.md).

    Args:
        runs: R.
        obs_dim: S.
        param_sizes: the number of parameters of each action (P_1 ... P_K); their sum is the width of x.
        hidden: hidden layer sizes (MP-DQN's Platform: ``(128,)``).
        activation: ``relu`` (MP-DQN), ``leaky_relu`` or ``tanh``.
        generator: source of the initial weights (hidden layers Kaiming-normal, output ``nn.Linear``-like).

    >>> q = MultiPassQ(2, obs_dim=9, param_sizes=[1, 1, 1])
    >>> q(torch.zeros(2, 5, 9), torch.zeros(2, 5, 3)).shape
    torch.Size([2, 5, 3])
    """

    pass_mask: Tensor

    def __init__(self, runs: int, obs_dim: int, param_sizes: Sequence[int], *, hidden: Sequence[int] = (128,),
                 activation: str = "relu", generator: torch.Generator | None = None):
        super().__init__()
        integer("runs", runs, ge=1)
        integer("obs_dim", obs_dim, ge=1)
        sizes = layer_sizes("param_sizes", param_sizes, ge=0)  # an action without parameters: its pass sees s only
        if not sum(sizes):
            raise ConfigError(f"param_sizes must name at least one action with parameters, got {sizes}")
        hidden = layer_sizes("hidden", hidden)
        if not hidden:
            raise ConfigError("hidden must have at least one layer for MultiPassQ, got []")
        self.activation = choice("activation", activation, tuple(ACTIVATIONS))
        self._act_ = ACTIVATIONS[activation]
        self.obs_dim, self.param_sizes, self.num_actions = obs_dim, sizes, len(sizes)
        width = sum(sizes)
        # the first layer on [s, x] as two blocks (initialised as one layer; _first joins them): the state's
        # and the parameters' weights keep their names in checkpoints
        self.state_in = BatchedLinear(runs, obs_dim, hidden[0], init="kaiming", fan_in=obs_dim + width,
                                      generator=generator)
        self.param_in = BatchedLinear(runs, width, hidden[0], init="kaiming", fan_in=obs_dim + width, bias=False,
                                      generator=generator)
        self.hidden = nn.ModuleList(BatchedLinear(runs, a, b, init="kaiming", generator=generator)
                                    for a, b in zip(hidden[:-1], hidden[1:]))
        self.out = BatchedLinear(runs, hidden[-1], len(sizes), init="torch", generator=generator)
        owner = torch.repeat_interleave(torch.arange(len(sizes)), torch.tensor(sizes))
        #: ``[K, sum P]``: 1 where parameter j belongs to action k (the inputs pass k keeps)
        self.register_buffer("pass_mask", (owner.unsqueeze(0) == torch.arange(len(sizes)).unsqueeze(1)).float())

    def _first(self, obs: Tensor, params: Tensor) -> Tensor:
        """The first layer's pre-activation ``[R, N, H]`` on ``obs [R, N, S]`` and ``params [R, N, sum P]``."""
        bias = self.state_in.bias
        assert bias is not None  # the state block carries the layer's bias
        # the bias as a weight row on an input of ones: one matmul writes the output once
        weight = torch.cat([self.state_in.weight, self.param_in.weight, bias.unsqueeze(1)], dim=1)  # [R, S+W+1, H]
        ones = obs.new_ones(()).expand(*obs.shape[:-1], 1)
        return torch.bmm(torch.cat([obs, params, ones], dim=-1), weight)

    def _trunk(self, h: Tensor) -> Tensor:
        """The hidden layers after the first pre-activation ``h [R, N, H]`` (which is overwritten)."""
        h = self._act_(h)
        for layer in self.hidden:
            h = self._act_(layer(h))
        return h

    def forward(self, obs: Tensor, params: Tensor) -> Tensor:
        """``[R, B, K]`` values; ``obs [R, B, S]``, ``params [R, B, sum P]`` (all actions' parameters)."""
        runs, batch = obs.shape[:2]
        k = self.num_actions
        states = obs.unsqueeze(2).expand(runs, batch, k, obs.shape[-1]).reshape(runs, batch * k, -1)
        passes = (params.unsqueeze(2) * self.pass_mask).reshape(runs, batch * k, -1)  # pass k keeps x_k
        h = self._trunk(self._first(states, passes)).view(runs, batch, k, -1)
        # output k of pass k only: q[r, b, k] = h[r, b, k] . w_out[r, :, k] + bias[r, k]; all K outputs of
        # every pass and then the diagonal, because one batched matmul is cheaper than the einsum's copies
        bias = self.out.bias
        assert bias is not None  # the output layer is built with a bias
        every = torch.matmul(h.view(runs, batch * k, -1), self.out.weight).view(runs, batch, k, k)
        return every.diagonal(dim1=2, dim2=3) + bias.unsqueeze(1)

    def chosen(self, obs: Tensor, params: Tensor, action: Tensor) -> Tensor:
        """``[R, B]`` Q(s, a, x_a) of one action per sample (``action [R, B]``): only pass a is run.

        The values of ``forward(obs, params).gather(-1, action)`` (up to rounding), at 1/K of the cost.
        """
        h = self._trunk(self._first(obs, params * self.pass_mask[action]))
        return self.out(h).gather(-1, action.unsqueeze(-1)).squeeze(-1)

    #: activations per block of :meth:`candidates` (``R K b C H`` elements): a block of 8 MB stays in the
    #: cache between the first layer, the activation and the output, where Goal's whole search (20 MB at
    #: R = 3) went to memory three times (R = 3: 5.4 -> 2.9 ms, R = 10: 17.7 -> 8.0; docs/PERFORMANCE.md)
    CANDIDATE_BLOCK = 1 << 21

    @torch.no_grad()
    def candidates(self, obs: Tensor, params: Tensor) -> Tensor:
        """``[R, B, C, K]``: Q(s_b, k, x_k) of C parameter vectors per state, without gradients.

        ``obs [R, B, S]``, ``params [R, B, C, sum P]``: the values of :meth:`forward` on every (state,
        candidate) pair, up to rounding, at a fraction of its cost when C is large (an actor's search
        among draws). The state's part of the first layer is computed once per state, not once per
        candidate and pass, and each pass adds only its own parameters' rows. The passes are laid out
        ``[R, K, b C, H]``, so that the output layer is one row-vector product per run and pass: on a CPU
        the skinny ``[N, H] @ [H, K]`` product of :meth:`forward` is several times slower. The states go
        in blocks of about :attr:`CANDIDATE_BLOCK` activations, each block's kept in the cache.
        """
        runs, batch, count, _ = params.shape
        per_state = runs * self.num_actions * count * self.state_in.weight.shape[-1]
        step = max(1, self.CANDIDATE_BLOCK // per_state)
        if step >= batch:
            return self._candidate_block(obs, params)
        return torch.cat([self._candidate_block(obs[:, i:i + step], params[:, i:i + step])
                          for i in range(0, batch, step)], dim=1)

    def _candidate_block(self, obs: Tensor, params: Tensor) -> Tensor:
        """:meth:`candidates` of one block of states."""
        runs, batch, count, _ = params.shape
        bias = self.state_in.bias
        assert bias is not None  # the state block carries the layer's bias
        state = torch.baddbmm(bias.unsqueeze(1), obs, self.state_in.weight).unsqueeze(2)  # [R, B, 1, H]
        width = state.shape[-1]
        pre = params.new_empty(runs, self.num_actions, batch, count, width)
        rows = self.param_in.weight.unsqueeze(2).unsqueeze(2)  # [R, W, 1, 1, H]
        offset = 0
        for k, size in enumerate(self.param_sizes):
            into = pre[:, k]
            if size == 0:
                into.copy_(state.expand_as(into))
            for j in range(offset, offset + size):
                if j == offset:  # one write of the pass: the state's part plus x_j's row
                    torch.addcmul(state, params[..., j:j + 1], rows[:, j], out=into)
                else:
                    into.addcmul_(params[..., j:j + 1], rows[:, j])
            offset += size
        h = self._trunk(pre.view(runs, -1, width))
        last = h.shape[-1]
        out_rows = self.out.weight.transpose(1, 2).reshape(runs * self.num_actions, 1, last)  # w_out[:, k] of pass k
        q = torch.bmm(out_rows, h.view(runs * self.num_actions, batch * count, last).transpose(1, 2))
        out_bias = self.out.bias
        assert out_bias is not None
        return q.view(runs, self.num_actions, batch, count).permute(0, 2, 3, 1) + out_bias.view(runs, 1, 1, -1)

    def full_pass(self, obs: Tensor, params: Tensor) -> Tensor:
        """One ordinary pass of the same network on ``[s, x]`` (all K outputs, ``[R, B, K]``): P-DQN's Q."""
        return self.out(self._trunk(self._first(obs, params)))


class ParamActor(nn.Module):
    """The parameters x(s) of every action, ``[R, B, sum P]`` (P-DQN's action-parameter network).

    As MP-DQN's ``ParamActor`` (``agents/pdqn.py``): an MLP (Kaiming-normal hidden layers) whose
    output layer starts near zero (weights N(0, ``out_std``^2), bias 0), plus a fixed linear
    *passthrough* from the state, ``x(s) = MLP(s) + s W_p + b_p``. The passthrough is a buffer, not
    a parameter: it starts at zero (learning from scratch) or at hand-crafted weights
    (:meth:`set_passthrough`, MP-DQN's ``initialise_params``), and the MLP learns the rest. The
    output is not squashed; inverting gradients keep it within the bounds.

    Args:
        runs: R.
        obs_dim: S.
        width: sum of the parameter sizes of all actions.
        hidden: hidden layer sizes (MP-DQN's Platform: ``(128,)``).
        activation: see :data:`ACTIVATIONS`.
        out_std: standard deviation of the output layer's initial weights (MP-DQN: 1e-4).
        generator: source of the initial weights.

    >>> ParamActor(2, 9, 3)(torch.zeros(2, 5, 9)).shape
    torch.Size([2, 5, 3])
    """

    pass_weight: Tensor
    pass_bias: Tensor

    def __init__(self, runs: int, obs_dim: int, width: int, *, hidden: Sequence[int] = (128,),
                 activation: str = "relu", out_std: float = 1e-4, generator: torch.Generator | None = None):
        super().__init__()
        integer("runs", runs, ge=1)
        integer("obs_dim", obs_dim, ge=1)
        integer("width", width, ge=1)
        hidden = layer_sizes("hidden", hidden)
        number("out_std", out_std, ge=0)
        self.activation = choice("activation", activation, tuple(ACTIVATIONS))
        self._act_ = ACTIVATIONS[activation]
        dims = [obs_dim, *hidden]
        self.hidden = nn.ModuleList(BatchedLinear(runs, a, b, init="kaiming", generator=generator)
                                    for a, b in zip(dims[:-1], dims[1:]))
        self.out = BatchedLinear(runs, dims[-1], width, init="normal" if out_std > 0 else "zeros", std=out_std,
                                 generator=generator)
        self.register_buffer("pass_weight", torch.zeros(runs, obs_dim, width))
        self.register_buffer("pass_bias", torch.zeros(runs, width))

    @torch.no_grad()
    def set_passthrough(self, weight: Tensor, bias: Tensor) -> None:
        """Set the fixed passthrough ``x += s W + b`` (``weight [S, width]`` or ``[R, S, width]``, ``bias [width]`` or
        ``[R, width]``), for example a hand-crafted initial policy."""
        self.pass_weight.copy_(torch.as_tensor(weight, dtype=torch.float32).expand_as(self.pass_weight))
        self.pass_bias.copy_(torch.as_tensor(bias, dtype=torch.float32).expand_as(self.pass_bias))

    def forward(self, obs: Tensor) -> Tensor:
        h = obs
        for layer in self.hidden:
            h = self._act_(layer(h))
        return self.out(h) + torch.baddbmm(self.pass_bias.unsqueeze(1), obs, self.pass_weight)


@torch.no_grad()
def polyak_update(target: nn.Module, source: nn.Module, tau: float) -> None:
    """``target <- (1 - tau) target + tau source``, every parameter (MP-DQN's ``soft_update_target_network``).

    ``tau = 1`` is a hard copy. Buffers (a fixed passthrough) are copied as they are.

    >>> a, b = BatchedLinear(1, 1, 1, init="zeros"), BatchedLinear(1, 1, 1, init="zeros")
    >>> _ = b.weight.data.fill_(1.0); polyak_update(a, b, 0.1); a.weight.item()
    0.10000000149011612
    """
    number("tau", tau, ge=0, le=1)
    tgt: list[Tensor] = list(target.parameters())
    src: list[Tensor] = list(source.parameters())
    if tau == 1.0:
        torch._foreach_copy_(tgt, src)
    else:
        torch._foreach_lerp_(tgt, src, tau)
    for t, s in zip(target.buffers(), source.buffers()):
        t.copy_(s)


def per_run_norm(tensors: Sequence[Tensor]) -> Tensor:
    """``[R]`` Euclidean norm of every run's slice of a list of ``[R, ...]`` tensors taken together."""
    return torch.stack([t.reshape(t.shape[0], -1).pow(2).sum(1) for t in tensors]).sum(0).sqrt()


def clip_per_run_(grads: Sequence[Tensor], max_norm: float) -> Tensor:
    """Scale every run's gradients (in place) so that their joint norm is at most ``max_norm``; returns the norms.

    ``torch.nn.utils.clip_grad_norm_`` per run: the norm of run r is over run r's slices of all
    tensors, so one run's large gradient never shrinks another's step. ``max_norm <= 0`` only
    measures.
    """
    norms = per_run_norm(grads)
    if max_norm > 0:
        scale = (max_norm / (norms + 1e-6)).clamp(max=1.0)
        torch._foreach_mul_(list(grads), [scale.view(-1, *([1] * (g.ndim - 1))) for g in grads])
    return norms
