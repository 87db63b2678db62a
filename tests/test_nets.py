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
