"""FlatParameters: the same updates as per-tensor clipping, Adam and target lerp, in one pass."""

from __future__ import annotations

import pytest
import torch
import torch.nn as nn
import torch.nn.functional as F
from hypothesis import given, settings
from hypothesis import strategies as st

from cleanrl_cbd.flat_params import FlatParameters


def _mlp(sizes: tuple[int, ...], seed: int = 0) -> nn.Sequential:
    torch.manual_seed(seed)
    layers: list[nn.Module] = []
    for a, b in zip(sizes[:-1], sizes[1:], strict=True):
        layers += [nn.Linear(a, b), nn.ReLU()]
    return nn.Sequential(*layers[:-1])


def _train(net: nn.Module, steps: int, max_norm: float, flat: bool) -> list[float]:
    """The DQN update of cbd_dqn.py, flat or per tensor; returns the losses."""
    gen = torch.Generator().manual_seed(1)
    if flat:
        params = FlatParameters(net)
        opt = torch.optim.Adam([params.param], lr=1e-3, fused=True)
    else:
        opt = torch.optim.Adam(net.parameters(), lr=1e-3, fused=True)
    losses = []
    for _ in range(steps):
        x = torch.randn(32, 4, generator=gen)
        y = torch.randn(32, 3, generator=gen) * 5
        loss = F.smooth_l1_loss(net(x), y)
        if flat:
            params.zero_grad()
            loss.backward()
            params.clip_grad_norm_(max_norm)
        else:
            opt.zero_grad()
            loss.backward()
            nn.utils.clip_grad_norm_(net.parameters(), max_norm)
        opt.step()
        losses.append(loss.item())
    return losses


def test_updates_equal_per_tensor_updates_bit_for_bit_when_not_clipping() -> None:
    a, b = _mlp((4, 16, 8, 3)), _mlp((4, 16, 8, 3))
    losses_a = _train(a, 50, max_norm=1e9, flat=False)
    losses_b = _train(b, 50, max_norm=1e9, flat=True)
    assert losses_a == losses_b
    for (name, p), (_, q) in zip(a.named_parameters(), b.named_parameters(), strict=True):
        assert torch.equal(p, q), name


def test_clipping_equals_per_tensor_clipping_up_to_the_norms_rounding() -> None:
    a, b = _mlp((4, 16, 8, 3)), _mlp((4, 16, 8, 3))
    losses_a = _train(a, 30, max_norm=0.05, flat=False)  # every step clips
    losses_b = _train(b, 30, max_norm=0.05, flat=True)
    assert losses_a == pytest.approx(losses_b, rel=1e-5)
    for p, q in zip(a.parameters(), b.parameters(), strict=True):
        torch.testing.assert_close(p, q, rtol=1e-5, atol=1e-6)


def test_clip_scales_by_hand_computed_factor() -> None:
    net = nn.Linear(2, 1, bias=True)
    flat = FlatParameters(net)
    flat.grad.copy_(torch.tensor([3.0, 0.0, 4.0]))  # weight (1, 2) then bias (1,): norm 5
    norm = flat.clip_grad_norm_(1.0)
    assert float(norm) == 5.0
    expected = torch.tensor([3.0, 0.0, 4.0]) * (1.0 / (5.0 + 1e-6))
    assert torch.equal(flat.grad, expected)
    assert torch.equal(net.weight.grad, expected[:2].view(1, 2))
    flat.grad.copy_(torch.tensor([0.3, 0.0, 0.4]))
    flat.clip_grad_norm_(1.0)  # within bounds: multiplied by exactly 1
    assert torch.equal(flat.grad, torch.tensor([0.3, 0.0, 0.4]))


@pytest.mark.parametrize(
    "grad",
    [[0.3, 0.0, 0.4], [3.0, -0.0, 4.0], [1e30, 2.0, 3.0], [float("nan"), 1.0, 2.0]],
    ids=["within", "above", "huge", "nan"],
)
def test_clip_gives_the_clamped_multiply_bit_for_bit(grad: list[float]) -> None:
    flat = FlatParameters(nn.Linear(2, 1))
    flat.grad.copy_(torch.tensor(grad))
    norm = torch.linalg.vector_norm(flat.grad)
    expected = flat.grad * torch.clamp(1.0 / (norm + 1e-6), max=1.0)  # the unskipped formula
    flat.clip_grad_norm_(1.0)
    assert torch.equal(flat.grad.isnan(), expected.isnan())
    assert torch.equal(flat.grad.nan_to_num(), expected.nan_to_num())
    assert torch.equal(flat.grad.signbit(), expected.signbit())


def test_gradients_stay_views_of_the_flat_buffer_after_backward_and_zero_grad() -> None:
    net = _mlp((4, 8, 2))
    flat = FlatParameters(net)
    opt = torch.optim.Adam([flat.param], lr=1e-2)
    for _ in range(3):
        opt.zero_grad()  # sets flat.param.grad to None; flat.zero_grad() re-attaches it
        flat.zero_grad()
        net(torch.ones(5, 4)).pow(2).sum().backward()
        opt.step()
    start, end = flat.grad.data_ptr(), flat.grad.data_ptr() + flat.grad.numel() * 4
    for p in net.parameters():
        assert p.grad is not None and start <= p.grad.data_ptr() < end
    assert flat.param.grad is flat.grad
    joined = torch.cat([p.grad.reshape(-1) for p in net.parameters()])
    assert torch.equal(joined, flat.grad)
    weights = torch.cat([p.detach().reshape(-1) for p in net.parameters()])
    assert torch.equal(weights, flat.param.detach())  # Adam's update reached the module


def test_state_dict_is_unchanged_and_loads_in_place() -> None:
    net, fresh = _mlp((4, 8, 2), seed=0), _mlp((4, 8, 2), seed=1)
    before = {k: v.clone() for k, v in net.state_dict().items()}
    flat = FlatParameters(net)
    after = net.state_dict()
    assert list(after) == list(before)
    assert all(torch.equal(before[k], after[k]) for k in before)
    net.load_state_dict(fresh.state_dict())
    assert torch.equal(
        flat.param.detach(), torch.cat([p.reshape(-1) for p in fresh.state_dict().values()])
    )


def test_lerp_matches_foreach_lerp_and_copies_exactly_at_one() -> None:
    online, target = _mlp((4, 8, 2), seed=0), _mlp((4, 8, 2), seed=1)
    reference = _mlp((4, 8, 2), seed=1)
    with torch.no_grad():
        torch._foreach_lerp_(list(reference.parameters()), list(online.parameters()), 0.005)
    source, dest = FlatParameters(online), FlatParameters(target, grad=False)
    dest.lerp_(source, 0.005)
    for p, q in zip(target.parameters(), reference.parameters(), strict=True):
        assert torch.equal(p, q)
    dest.lerp_(source, 1.0)
    for p, q in zip(target.parameters(), online.parameters(), strict=True):
        assert torch.equal(p, q)


def test_bad_input_is_refused_by_name() -> None:
    with pytest.raises(ValueError, match="no parameters"):
        FlatParameters(nn.ReLU())
    mixed = nn.Sequential(nn.Linear(2, 2), nn.Linear(2, 2).double())
    with pytest.raises(ValueError, match=r"1\.weight is torch\.float64"):
        FlatParameters(mixed)
    a, b = FlatParameters(_mlp((4, 8, 2))), FlatParameters(_mlp((4, 9, 2)), grad=False)
    with pytest.raises(ValueError, match="the networks differ"):
        b.lerp_(a, 1.0)
    with pytest.raises(RuntimeError, match="without gradients"):
        b.zero_grad()


@settings(max_examples=25, deadline=None)
@given(st.lists(st.integers(1, 12), min_size=2, max_size=5))
def test_every_parameter_is_one_contiguous_slice_in_order(sizes: list[int]) -> None:
    net = _mlp(tuple(sizes))
    values = torch.cat([p.detach().reshape(-1) for p in net.parameters()])
    flat = FlatParameters(net)
    assert torch.equal(flat.param.detach(), values)
    offset = 0
    for p in net.parameters():
        assert p.data_ptr() == flat.param.data_ptr() + 4 * offset
        offset += p.numel()
    assert offset == flat.param.numel()
