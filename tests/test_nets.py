import torch

from torchparam.nets import Actor, Critic, QHead, RunNet


def test_closed_form_step_equals_autograd_step_for_linear_nets():
    g = torch.Generator().manual_seed(0)
    x = torch.randn(5, 3, generator=g)
    coeff = torch.randn(5, 4, generator=g)
    a = RunNet(5, 3, 4, bias=True, out_init_scale=1.0, generator=torch.Generator().manual_seed(1))
    b = RunNet(5, 3, 4, bias=True, out_init_scale=1.0, grad="autograd", generator=torch.Generator().manual_seed(1))
    assert a.closed_form and not b.closed_form
    a.ascend(x, coeff)
    b.ascend(x, coeff)
    for pa, pb in zip(a.parameters(), b.parameters()):
        assert torch.allclose(pa, pb, atol=1e-6)


def test_mlp_step_is_coefficient_times_gradient_of_output():
    torch.manual_seed(0)
    net = RunNet(2, 3, 2, hidden=[8], init_scale=1.0, out_init_scale=1.0, generator=torch.Generator().manual_seed(0))
    x = torch.randn(2, 3)
    coeff = torch.tensor([[0.5, 0.0], [0.0, -2.0]])
    before = [p.detach().clone() for p in net.parameters()]
    expected = []
    for p in net.parameters():
        p.grad = None
    (net(x) * coeff).sum().backward()
    expected = [b + p.grad for b, p in zip(before, net.parameters())]
    net.ascend(x, coeff)
    for p, e in zip(net.parameters(), expected):
        assert torch.allclose(p, e, atol=1e-6)


def test_each_runs_weights_move_only_with_its_own_coefficient():
    net = RunNet(3, 2, 2, hidden=[4], out_init_scale=1.0, generator=torch.Generator().manual_seed(0))
    x = torch.randn(3, 2)
    before = [p.detach().clone() for p in net.parameters()]
    net.ascend(x, torch.tensor([[0.0, 0.0], [1.0, 1.0], [0.0, 0.0]]))
    for b, p in zip(before, net.parameters()):
        assert torch.equal(b[0], p[0]) and torch.equal(b[2], p[2]) and not torch.equal(b[1], p[1])


def test_head_shapes_and_offsets():
    x = torch.ones(4, 1)
    assert QHead(4, 1, 6)(x).shape == (4, 6)
    assert Critic(4, 1)(x).shape == (4,)
    actor = Actor(4, 1, 6, 2, offset=torch.full((4, 12), 3.0))
    assert actor(x).shape == (4, 6, 2) and bool((actor(x) == 3.0).all())


def _one_unit_net(step: str, a: float) -> RunNet:
    """y = c tanh(a x + b) + d with a, b, c, d = a, 0, 3, 0.25: every derivative is written out by hand below."""
    net = RunNet(1, 1, 1, hidden=[1], activation="tanh", step=step)
    with torch.no_grad():
        net.layers[0].weight.fill_(a)
        net.layers[0].bias.fill_(0.0)
        net.layers[1].weight.fill_(3.0)
        net.layers[1].bias.fill_(0.25)
    return net


def test_mlp_step_matches_the_chain_rule_worked_by_hand():
    # z = atanh(0.5) at x = 1, so tanh z = 0.5 and tanh' z = 1 - 0.25 = 0.75:
    # dy/dc = 0.5, dy/dd = 1, dy/da = c tanh' x = 2.25, dy/db = c tanh' = 2.25; the step is 0.1 times each.
    net = _one_unit_net("plain", 0.5493061443340549)
    net.ascend(torch.ones(1, 1), torch.full((1, 1), 0.1))
    w1, b1, w2, b2 = (p.item() for p in net.parameters())
    assert abs(w1 - (0.5493061443340549 + 0.225)) < 1e-6 and abs(b1 - 0.225) < 1e-6
    assert abs(w2 - (3.0 + 0.05)) < 1e-6 and abs(b2 - (0.25 + 0.1)) < 1e-6


def test_normalized_step_divides_by_the_squared_gradient_norm_worked_by_hand():
    # the same net: |dy/dw|^2 = 0.5^2 + 1 + 2.25^2 + 2.25^2 = 11.375, so each weight moves 0.1 * dy/dw / 11.375
    net = _one_unit_net("normalized", 0.5493061443340549)
    net.ascend(torch.ones(1, 1), torch.full((1, 1), 0.1))
    w1, b1, w2, b2 = (p.item() for p in net.parameters())
    k = 0.1 / 11.375
    assert abs(w1 - (0.5493061443340549 + 2.25 * k)) < 1e-6 and abs(b1 - 2.25 * k) < 1e-6
    assert abs(w2 - (3.0 + 0.5 * k)) < 1e-6 and abs(b2 - (0.25 + k)) < 1e-6
