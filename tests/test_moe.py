"""The MoE layer and its losses against values computed by hand on a tiny case (N=4, top-2, B=3)."""

import math

import pytest
import torch

from moedp.policy import MoE, MoEConfig, RouterOverride, entropy_loss, load_balance_loss
from moedp.policy.migration import stack_per_expert_keys, stack_per_expert_optimizer_state

# z_b is the b-th unit vector, so the router logits of sample b are column b of W_g.
LOGITS = [[2.0, 1.0, 0.0, 0.0], [0.0, 3.0, 0.0, 1.0], [1.0, 0.0, 0.0, 2.0]]
TOP2 = [(0, 1), (1, 3), (3, 0)]  # by hand, in descending probability


def softmax(row):
    exps = [math.exp(v) for v in row]
    return [e / sum(exps) for e in exps]


def expert(layer: MoE, i: int, x: torch.Tensor) -> torch.Tensor:
    """Expert i's MLP written out from its stacked weights: the reference the layer must match."""
    (w0, b0), (w1, b1) = layer.experts.layer(0), layer.experts.layer(1)
    return layer.experts.activation(x @ w0[i].T + b0[i]) @ w1[i].T + b1[i]


def expert_grads(layer: MoE, i: int) -> list[torch.Tensor]:
    return [p.grad[i] for p in layer.experts.parameters()]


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
        expected = sum(probs[i] * expert(layer, i, z[b]) for i in TOP2[b])  # not renormalised
        torch.testing.assert_close(out[b], expected)
        assert tuple(routing.indices[b].tolist()) == TOP2[b]
        torch.testing.assert_close(routing.probs[b], torch.tensor(probs))


def test_renormalised_option_rescales_topk_weights_to_one():
    layer, z = make_layer(renormalize=True)
    out, routing = layer(z)
    torch.testing.assert_close(routing.weights.sum(-1), torch.ones(3))
    probs = softmax(LOGITS[0])
    norm = probs[0] + probs[1]
    expected = probs[0] / norm * expert(layer, 0, z[0]) + probs[1] / norm * expert(layer, 1, z[0])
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
        assert all(p.abs().sum() > 0 for p in expert_grads(layer, i))
    # never selected: its weights are in the batched matmul, but no row reaches it: zero gradient
    assert all(p.abs().sum() == 0 for p in expert_grads(layer, 2))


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
                expected[b, t] += routing.weights[b, t, slot] * expert(layer, e, z[b, t])
    torch.testing.assert_close(out, expected)
    out.sum().backward()  # every selected expert gets a gradient
    assert all(
        p.abs().sum() > 0 for e in set(routing.indices.flatten().tolist()) for p in expert_grads(layer, e)
    )


def test_override_forces_one_expert_and_changes_output():
    layer, z = make_layer()
    routed, _ = layer(z)
    forced, routing = layer(z, RouterOverride.expert(2, 4))
    assert routing.overridden and (routing.indices == 2).all()
    torch.testing.assert_close(forced, expert(layer, 2, z))
    assert not torch.allclose(forced, routed)
    torch.testing.assert_close(routing.probs[0], torch.tensor(softmax(LOGITS[0])))  # router still reported


def test_override_with_weights_and_per_sample():
    layer, z = make_layer()
    out, routing = layer(z, RouterOverride.experts({1: 0.25, 2: 0.75}, 4))
    torch.testing.assert_close(out, 0.25 * expert(layer, 1, z) + 0.75 * expert(layer, 2, z))
    assert dict(zip(routing.indices[0].tolist(), routing.weights[0].tolist())) == {1: 0.25, 2: 0.75}
    out, routing = layer(z, RouterOverride.per_sample([3, 0, 2], 4))
    assert routing.indices[:, 0].tolist() == [3, 0, 2]
    torch.testing.assert_close(out[1], expert(layer, 0, z[1]))


def test_override_broadcasts_over_observation_steps():
    layer, _ = make_layer()
    z = torch.randn(3, 2, 4)  # (B, To, d): routing is per observation step
    out, routing = layer(z, RouterOverride.per_sample([1, 2, 3], 4))
    assert routing.indices.shape == (3, 2, 1) and routing.indices[2, 1, 0] == 3
    torch.testing.assert_close(out[0, 1], expert(layer, 1, z[0, 1]))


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


def per_expert_layout(layer: MoE, prefix: str = "") -> dict[str, torch.Tensor]:
    """The layer's weights under the keys of the per-expert layout (nn.ModuleList of
    nn.Sequential(Linear, activation, Linear)) that checkpoints used before ExpertStack."""
    state = {f"{prefix}router.weight": layer.router.weight.detach().clone()}
    for index in range(layer.experts.num_layers):
        weight, bias = layer.experts.layer(index)
        for i in range(layer.num_experts):
            state[f"{prefix}experts.{i}.{2 * index}.weight"] = weight[i].detach().clone()
            state[f"{prefix}experts.{i}.{2 * index}.bias"] = bias[i].detach().clone()
    return state


def test_stacked_experts_are_initialised_as_per_expert_linears_were():
    torch.manual_seed(3)
    layer = MoE(6, MoEConfig(num_experts=3, top_k=2))
    torch.manual_seed(3)  # the old construction: router, then expert by expert, Linear by Linear
    router = torch.nn.Linear(6, 3, bias=False)
    linears = [(torch.nn.Linear(6, 12), torch.nn.Linear(12, 6)) for _ in range(3)]
    assert torch.equal(layer.router.weight, router.weight)
    for i, (first, second) in enumerate(linears):
        assert torch.equal(layer.experts.weight_0[i], first.weight) and torch.equal(
            layer.experts.bias_1[i], second.bias
        )


def test_per_expert_checkpoint_keys_load_into_the_stack():
    layer, z = make_layer()
    old = per_expert_layout(layer, prefix="moe.")
    fresh = MoE(4, MoEConfig(num_experts=4, top_k=2, expert_hidden_dim=5))
    fresh.load_state_dict({k.removeprefix("moe."): v for k, v in old.items()})  # via the load hook
    assert torch.equal(fresh(z)[0], layer(z)[0])
    stacked = stack_per_expert_keys(dict(old))
    assert sorted(stacked) == [
        "moe.experts.bias_0",
        "moe.experts.bias_1",
        "moe.experts.weight_0",
        "moe.experts.weight_1",
        "moe.router.weight",
    ]
    assert torch.equal(stacked["moe.experts.weight_1"], layer.experts.weight_1)


def test_a_per_expert_optimiser_state_resumes_as_the_stacked_one():
    """AdamW moments saved for per-expert tensors, mapped onto the stack, continue the same run."""
    torch.manual_seed(0)
    model = torch.nn.Sequential(torch.nn.Linear(4, 4), MoE(4, MoEConfig(num_experts=3, top_k=2)))
    z = torch.randn(8, 4)
    optimizer = torch.optim.AdamW(model.parameters(), lr=1e-2)
    for _ in range(2):
        model(z)[0].sum().backward()  # the MoE ends the Sequential: (output, routing)
        optimizer.step()
        optimizer.zero_grad()
    state = optimizer.state_dict()
    moe = model[1]
    entries = [state["state"][index] for index in range(len(list(model.parameters())))]
    head, stack = entries[:3], entries[3:]  # Linear weight and bias, router weight; then the stack
    # the old order: expert by expert, and within each its layers' weight and bias
    unstacked = [
        {k: v[i] if v.ndim else v for k, v in stack[position].items()}
        for i in range(moe.num_experts)
        for position in range(2 * moe.experts.num_layers)
    ]
    old_state = {
        "state": dict(enumerate(head + unstacked)),
        "param_groups": [{**state["param_groups"][0], "params": list(range(3 + len(unstacked)))}],
    }
    restacked = stack_per_expert_optimizer_state(old_state, model)
    assert restacked["param_groups"][0]["params"] == state["param_groups"][0]["params"]
    for index, entry in state["state"].items():
        for key, value in entry.items():
            assert torch.equal(restacked["state"][index][key], value), (index, key)
    assert stack_per_expert_optimizer_state(state, model) is state
