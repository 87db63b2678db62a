"""Batched per-run networks: multi-pass Q, the actor, Polyak updates and per-run clipping."""

from __future__ import annotations

import pytest
import torch

from torchparam.errors import ConfigError
from torchparam.learners.networks import MultiPassQ, ParamActor, clip_per_run_, per_run_norm, polyak_update

pytestmark = pytest.mark.usefixtures("one_thread")


def _q(sizes=(1, 2, 1), runs=2, hidden=(16, 8)):
    return MultiPassQ(runs, 5, list(sizes), hidden=hidden, generator=torch.Generator().manual_seed(0))


def test_multipass_q_equals_k_separate_evaluations():
    q = _q()
    gen = torch.Generator().manual_seed(1)
    obs, params = torch.randn(2, 7, 5, generator=gen), torch.randn(2, 7, 4, generator=gen)
    out = q(obs, params)
    assert out.shape == (2, 7, 3)
    offsets, sizes = [0, 1, 3], [1, 2, 1]
    for k in range(3):  # pass k: the full network on [s, x] with every parameter but x_k zeroed
        x = torch.zeros_like(params)
        x[..., offsets[k]:offsets[k] + sizes[k]] = params[..., offsets[k]:offsets[k] + sizes[k]]
        torch.testing.assert_close(out[..., k], q.full_pass(obs, x)[..., k], rtol=1e-5, atol=1e-6)
    # and the value of action k does not depend on the other actions' parameters
    other = params.clone()
    other[..., 1:] = 5.0
    torch.testing.assert_close(q(obs, other)[..., 0], out[..., 0], rtol=1e-5, atol=1e-6)


def _plain_mlp(x, layers, act):
    """A restatement with out-of-place ops: ``layers`` are (weight [in, out], bias [out]) of one run."""
    for i, (w, b) in enumerate(layers):
        x = x @ w + b
        if i < len(layers) - 1:
            x = act(x)
    return x


def _plain_q(q, obs, params, act, how, action=None):
    """MultiPassQ restated run by run on ``[s, x]`` with the module's own (leaf) parameters."""
    out = []
    for r in range(obs.shape[0]):
        first = (torch.cat([q.state_in.weight[r], q.param_in.weight[r]]), q.state_in.bias[r])
        layers = [first, *[(lay.weight[r], lay.bias[r]) for lay in q.hidden], (q.out.weight[r], q.out.bias[r])]
        if how == "full_pass":
            out.append(_plain_mlp(torch.cat([obs[r], params[r]], -1), layers, act))
        elif how == "forward":  # pass k: x_k only, output k
            out.append(torch.stack([_plain_mlp(torch.cat([obs[r], params[r] * q.pass_mask[k]], -1), layers, act)[:, k]
                                    for k in range(q.num_actions)], -1))
        else:  # chosen: only the pass of each sample's action
            x = params[r] * q.pass_mask[action[r]]
            out.append(_plain_mlp(torch.cat([obs[r], x], -1), layers, act).gather(-1, action[r, :, None])[:, 0])
    return torch.stack(out)


def _randomize(module, gen):
    with torch.no_grad():  # every weight and bias nonzero, so a wrong or missing term shows
        for p in module.parameters():
            p.copy_(torch.randn(p.shape, generator=gen) * 0.5)


@pytest.mark.parametrize("hidden", [(16,), (16, 8)])
@pytest.mark.parametrize("activation, act", [("relu", torch.relu), ("tanh", torch.tanh),
                                             ("leaky_relu", torch.nn.functional.leaky_relu)])
def test_multipass_q_and_actor_values_and_gradients_match_a_plain_network(activation, act, hidden):
    """The fused first layer and the in-place activations give the values and the gradients (every parameter,
    and the inputs: P-DQN's actor ascends dQ/dx) of a plain out-of-place MLP, for all three evaluations."""
    gen = torch.Generator().manual_seed(4)
    q = MultiPassQ(2, 5, [1, 2, 1], hidden=hidden, activation=activation, generator=gen)
    actor = ParamActor(2, 5, 4, hidden=hidden, activation=activation, out_std=0.3, generator=gen)
    _randomize(q, gen)
    _randomize(actor, gen)
    obs = torch.randn(2, 7, 5, generator=gen).requires_grad_(True)
    params = torch.randn(2, 7, 4, generator=gen).requires_grad_(True)
    action = torch.randint(0, 3, (2, 7), generator=gen)
    wrt = [*q.parameters(), obs, params]
    for how, got in [("forward", lambda: q(obs, params)), ("full_pass", lambda: q.full_pass(obs, params)),
                     ("chosen", lambda: q.chosen(obs, params, action))]:
        want = _plain_q(q, obs, params, act, how, action)
        value = got()
        torch.testing.assert_close(value, want, rtol=1e-5, atol=1e-5, msg=how)
        weight = torch.randn(want.shape, generator=gen)
        for g, w in zip(torch.autograd.grad((value * weight).sum(), wrt),
                        torch.autograd.grad((want * weight).sum(), wrt)):
            torch.testing.assert_close(g, w, rtol=1e-5, atol=1e-5, msg=how)
    a_wrt = [*actor.parameters(), obs]
    a_want = torch.stack([_plain_mlp(obs[r], [(lay.weight[r], lay.bias[r]) for lay in (*actor.hidden, actor.out)],
                                     act) for r in range(2)])
    a_value = actor(obs)
    torch.testing.assert_close(a_value, a_want, rtol=1e-5, atol=1e-5)
    for g, w in zip(torch.autograd.grad(a_value.pow(2).sum(), a_wrt), torch.autograd.grad(a_want.pow(2).sum(), a_wrt)):
        torch.testing.assert_close(g, w, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("sizes, hidden, activation", [((1, 2, 1), (16, 8), "relu"), ((2, 0, 1), (16,), "tanh"),
                                                       ((1, 1), (12,), "leaky_relu")])
def test_candidates_equal_forward_on_every_state_candidate_pair(sizes, hidden, activation):
    """The search's evaluation (the state's part once per state, passes laid out per action) gives forward's
    values, an action without parameters included; and it records no graph."""
    gen = torch.Generator().manual_seed(5)
    q = MultiPassQ(2, 5, list(sizes), hidden=hidden, activation=activation, generator=gen)
    _randomize(q, gen)
    obs, params = torch.randn(2, 4, 5, generator=gen), torch.randn(2, 4, 6, sum(sizes), generator=gen)
    got = q.candidates(obs, params)
    assert got.shape == (2, 4, 6, len(sizes)) and not got.requires_grad
    want = q(obs.unsqueeze(2).expand(2, 4, 6, 5).reshape(2, 24, 5), params.reshape(2, 24, -1)).reshape(got.shape)
    torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("block", [1, 2 * 3 * 6 * 16, 2 * 3 * 6 * 16 * 3 + 1])
def test_candidates_in_blocks_of_states_equal_one_block(block):
    """Blocks of one state, of one state's activations exactly, and of three states (4 = 3 + 1: a short
    last block) give the values of one block over all states."""
    gen = torch.Generator().manual_seed(6)
    q = MultiPassQ(2, 5, [1, 2, 1], hidden=(16, 8), generator=gen)
    _randomize(q, gen)
    obs, params = torch.randn(2, 4, 5, generator=gen), torch.randn(2, 4, 6, 4, generator=gen)
    whole = q.candidates(obs, params)
    q.CANDIDATE_BLOCK = block
    torch.testing.assert_close(q.candidates(obs, params), whole, rtol=1e-6, atol=1e-6)


def test_multipass_chosen_equals_the_gathered_pass():
    q = _q()
    gen = torch.Generator().manual_seed(2)
    obs, params = torch.randn(2, 9, 5, generator=gen), torch.randn(2, 9, 4, generator=gen)
    action = torch.randint(0, 3, (2, 9), generator=gen)
    torch.testing.assert_close(q.chosen(obs, params, action), q(obs, params).gather(-1, action.unsqueeze(-1))[..., 0],
                               rtol=1e-5, atol=1e-6)


def test_runs_have_their_own_weights_and_outputs():
    q = _q(runs=3)
    obs, params = torch.randn(3, 4, 5), torch.randn(3, 4, 4)
    out = q(obs, params)
    obs2 = obs.clone()
    obs2[1] += 1.0
    out2 = q(obs2, params)
    assert torch.equal(out2[0], out[0]) and torch.equal(out2[2], out[2]) and not torch.equal(out2[1], out[1])
    assert not torch.equal(q.out.weight[0], q.out.weight[1])  # independent initial draws


def test_param_actor_starts_near_zero_and_passthrough_sets_priors():
    actor = ParamActor(2, 5, 3, hidden=(16,), generator=torch.Generator().manual_seed(0))
    x = actor(torch.randn(2, 6, 5))
    assert x.shape == (2, 6, 3) and x.abs().max() < 0.05
    actor.set_passthrough(torch.zeros(5, 3), torch.tensor([-0.8, -0.97, 0.86]))
    x = actor(torch.randn(2, 6, 5))
    torch.testing.assert_close(x.mean((0, 1)), torch.tensor([-0.8, -0.97, 0.86]), atol=0.05, rtol=0)
    assert "pass_bias" not in dict(actor.named_parameters())  # fixed: a buffer, never trained


def test_polyak_update_and_hard_copy():
    src, tgt = _q(), _q()
    for p in src.parameters():
        p.data.fill_(1.0)
    for p in tgt.parameters():
        p.data.fill_(0.0)
    polyak_update(tgt, src, 0.1)
    assert all(torch.allclose(p, torch.full_like(p, 0.1)) for p in tgt.parameters())
    polyak_update(tgt, src, 0.1)
    assert all(torch.allclose(p, torch.full_like(p, 0.19)) for p in tgt.parameters())
    polyak_update(tgt, src, 1.0)
    assert all(torch.equal(p, s) for p, s in zip(tgt.parameters(), src.parameters()))
    with pytest.raises(ConfigError, match="tau must be .*, got 1.5"):
        polyak_update(tgt, src, 1.5)


def test_clip_per_run_scales_each_run_alone():
    grads = [torch.tensor([[3.0, 0.0], [0.3, 0.0]]), torch.tensor([[[4.0]], [[0.4]]])]
    norms = clip_per_run_(grads, 1.0)
    assert norms.tolist() == [pytest.approx(5.0), pytest.approx(0.5)]
    assert per_run_norm(grads).tolist() == [pytest.approx(1.0, abs=1e-5), pytest.approx(0.5)]
    assert grads[0][1].tolist() == [pytest.approx(0.3), 0.0]  # run 1 was within the bound: untouched


def test_bad_sizes_name_the_key():
    with pytest.raises(ConfigError, match=r"hidden\[0\] must be .*, got 0"):
        MultiPassQ(1, 3, [1], hidden=(0,))
    with pytest.raises(ConfigError, match="activation must be one of"):
        ParamActor(1, 3, 1, activation="swish")
    with pytest.raises(ConfigError, match=r"param_sizes\[1\] must be .*, got -1"):
        MultiPassQ(1, 3, [1, -1])
    with pytest.raises(ConfigError, match=r"at least one action with parameters, got \[0, 0\]"):
        MultiPassQ(1, 3, [0, 0])


def test_an_action_without_parameters_is_valued_from_the_state_alone():
    """gym-hybrid's brake has no parameter: its pass sees the state, whatever the other actions' parameters."""
    q = _q(sizes=(2, 0, 1))
    gen = torch.Generator().manual_seed(6)
    _randomize(q, gen)
    obs, params = torch.randn(2, 7, 5, generator=gen), torch.randn(2, 7, 3, generator=gen)
    out = q(obs, params)
    torch.testing.assert_close(out[..., 1], q.full_pass(obs, torch.zeros_like(params))[..., 1], rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(q(obs, params * 3.0)[..., 1], out[..., 1], rtol=1e-5, atol=1e-6)
