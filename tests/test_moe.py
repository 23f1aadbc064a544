"""The MoE layer and its losses against values computed by hand on a tiny case (N=4, top-2, B=3)."""

import math

import pytest
import torch

from moedp.policy import MoE, MoEConfig, RouterOverride, entropy_loss, load_balance_loss

# z_b is the b-th unit vector, so the router logits of sample b are column b of W_g.
LOGITS = [[2.0, 1.0, 0.0, 0.0], [0.0, 3.0, 0.0, 1.0], [1.0, 0.0, 0.0, 2.0]]
TOP2 = [(0, 1), (1, 3), (3, 0)]  # by hand, in descending probability


def softmax(row):
    exps = [math.exp(v) for v in row]
    return [e / sum(exps) for e in exps]


def make_layer(**overrides) -> tuple[MoE, torch.Tensor]:
    torch.manual_seed(0)
    layer = MoE(4, MoEConfig(num_experts=4, top_k=2, expert_hidden_dim=5, **overrides))
    with torch.no_grad():
        layer.router.weight.zero_()
        layer.router.weight[:, :3] = torch.tensor(LOGITS).T  # weight[i, b] = logit of expert i for z_b
    return layer, torch.eye(4)[:3]


def test_output_is_probability_weighted_sum_of_the_top2_experts():
    layer, z = make_layer()
    out, routing = layer(z)
    for b in range(3):
        probs = softmax(LOGITS[b])
        expected = sum(probs[i] * layer.experts[i](z[b]) for i in TOP2[b])  # not renormalised
        torch.testing.assert_close(out[b], expected)
        assert tuple(routing.indices[b].tolist()) == TOP2[b]
        torch.testing.assert_close(routing.probs[b], torch.tensor(probs))


def test_renormalised_option_rescales_topk_weights_to_one():
    layer, z = make_layer(renormalize=True)
    out, routing = layer(z)
    torch.testing.assert_close(routing.weights.sum(-1), torch.ones(3))
    probs = softmax(LOGITS[0])
    norm = probs[0] + probs[1]
    expected = probs[0] / norm * layer.experts[0](z[0]) + probs[1] / norm * layer.experts[1](z[0])
    torch.testing.assert_close(out[0], expected)


def test_load_balance_loss_by_hand():
    layer, z = make_layer()
    _, routing = layer(z)
    probs = [softmax(r) for r in LOGITS]
    mean_p = [sum(p[i] for p in probs) / 3 for i in range(4)]
    f_argmax = [1 / 3, 1 / 3, 0.0, 1 / 3]  # argmax experts: 0, 1, 3
    expected = 4 * sum(f * p for f, p in zip(f_argmax, mean_p))
    assert load_balance_loss(routing).item() == pytest.approx(expected, rel=1e-6)
    counts = [2, 2, 0, 2]  # top-2 assignments per expert, out of 6
    expected_topk = 4 * sum(c / 6 * p for c, p in zip(counts, mean_p))
    assert load_balance_loss(routing, "topk").item() == pytest.approx(expected_topk, rel=1e-6)


def test_entropy_loss_by_hand():
    layer, z = make_layer()
    _, routing = layer(z)
    expected = -sum(p * math.log(p + 1e-8) for row in LOGITS for p in softmax(row)) / 3
    assert entropy_loss(routing).item() == pytest.approx(expected, rel=1e-6)


def test_uniform_router_has_max_entropy_and_unit_balance():
    layer, z = make_layer()
    with torch.no_grad():
        layer.router.weight.zero_()
    _, routing = layer(z)
    assert entropy_loss(routing).item() == pytest.approx(math.log(4), rel=1e-5)
    assert load_balance_loss(routing).item() == pytest.approx(1.0, rel=1e-5)  # N * sum f_i / N


def test_gradients_reach_router_and_selected_experts_only():
    layer, z = make_layer()
    out, routing = layer(z)
    (out.sum() + load_balance_loss(routing) + entropy_loss(routing)).backward()
    assert layer.router.weight.grad.abs().sum() > 0
    for i in (0, 1, 3):  # selected by some sample
        assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in layer.experts[i].parameters())
    # never selected: its weights are in the batched matmul, but no row reaches it: zero gradient
    assert all(p.grad is not None and p.grad.abs().sum() == 0 for p in layer.experts[2].parameters())


@pytest.mark.parametrize("batch", [1, 4, 200])
def test_dispatch_equals_running_each_selected_expert_on_its_rows(batch):
    torch.manual_seed(1)
    layer = MoE(6, MoEConfig(num_experts=5, top_k=3))
    z = torch.randn(batch, 2, 6)
    out, routing = layer(z)
    expected = torch.zeros_like(z)
    for b in range(batch):
        for t in range(2):
            for slot in range(3):
                e = routing.indices[b, t, slot]
                expected[b, t] += routing.weights[b, t, slot] * layer.experts[e](z[b, t])
    torch.testing.assert_close(out, expected)
    out.sum().backward()  # every selected expert gets a gradient
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for e in set(routing.indices.flatten().tolist())
               for p in layer.experts[e].parameters())


def test_override_forces_one_expert_and_changes_output():
    layer, z = make_layer()
    routed, _ = layer(z)
    forced, routing = layer(z, RouterOverride.expert(2, 4))
    assert routing.overridden and (routing.indices == 2).all()
    torch.testing.assert_close(forced, layer.experts[2](z))
    assert not torch.allclose(forced, routed)
    torch.testing.assert_close(routing.probs[0], torch.tensor(softmax(LOGITS[0])))  # router still reported


def test_override_with_weights_and_per_sample():
    layer, z = make_layer()
    out, routing = layer(z, RouterOverride.experts({1: 0.25, 2: 0.75}, 4))
    torch.testing.assert_close(out, 0.25 * layer.experts[1](z) + 0.75 * layer.experts[2](z))
    torch.testing.assert_close(routing.dense_weights()[0], torch.tensor([0.0, 0.25, 0.75, 0.0]))
    out, routing = layer(z, RouterOverride.per_sample([3, 0, 2], 4))
    assert routing.indices[:, 0].tolist() == [3, 0, 2]
    torch.testing.assert_close(out[1], layer.experts[0](z[1]))


def test_override_broadcasts_over_observation_steps():
    layer, _ = make_layer()
    z = torch.randn(3, 2, 4)  # (B, To, d): routing is per observation step
    out, routing = layer(z, RouterOverride.per_sample([1, 2, 3], 4))
    assert routing.indices.shape == (3, 2, 1) and routing.indices[2, 1, 0] == 3
    torch.testing.assert_close(out[0, 1], layer.experts[1](z[0, 1]))


@pytest.mark.parametrize(
    "make",
    [
        lambda: RouterOverride.expert(4, 4),
        lambda: RouterOverride(torch.zeros(4)),
        lambda: RouterOverride.per_sample([0, 9], 4),
    ],
)
def test_bad_overrides_fail_clearly(make):
    with pytest.raises(ValueError):
        make()


def test_override_of_wrong_size_is_rejected_at_forward():
    layer, z = make_layer()
    with pytest.raises(ValueError, match="8 experts, the layer has 4"):
        layer(z, RouterOverride.expert(0, 8))
