"""The Mixture-of-Experts layer of MoE-DP and its two auxiliary losses (paper Sec. III-B).

    g_t  = softmax(W_g z_t)                              router, one distribution per obs step
    z'_t = sum_{i in TopK(g_t)} g_{t,i} * E_i(z_t)        only the k selected experts contribute

`MoE.forward` returns z' and a `RoutingInfo`; the losses are pure functions of RoutingInfo.
A `RouterOverride` replaces the router's choice at inference without touching any weight:
that is the handle for steering the policy (oracle, person, VLM).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from moedp.policy.activations import make_activation
from moedp.policy.config import DenseMlpConfig, MoEConfig
from moedp.policy.migration import default_pruned, stack_per_expert_keys
from moedp.policy.precision import full_precision

ENTROPY_EPS = 1e-8
FEW_ROWS = 16  # MoE.forward(few_rows=True) routes this many (row, expert) assignments one expert at a time


@dataclass
class RoutingInfo:
    """What the router computed and what was actually used, for one forward pass.

    Leading dims `...` are those of the input without its feature dim, e.g. (B, To).
    """

    logits: torch.Tensor  # (..., N) router logits
    probs: torch.Tensor  # (..., N) softmax of the logits (the router's opinion, even when overridden)
    indices: torch.Tensor  # (..., k) experts that were run
    weights: torch.Tensor  # (..., k) weights applied to those experts' outputs
    overridden: bool = False

    @property
    def num_experts(self) -> int:
        return self.probs.shape[-1]

    def detach(self) -> "RoutingInfo":
        return RoutingInfo(
            self.logits.detach(),
            self.probs.detach(),
            self.indices.detach(),
            self.weights.detach(),
            self.overridden,
        )


class RouterOverride:
    """Forces the experts used by an MoE forward pass.

    Build it with one of the constructors; `weights` is (N,) for the whole batch or (B, N) per
    sample (broadcast over observation steps). Experts with weight 0 contribute nothing.
    """

    def __init__(self, weights: torch.Tensor):
        weights = torch.as_tensor(weights, dtype=torch.float32)
        if weights.ndim not in (1, 2):
            raise ValueError(f"override weights must be (N,) or (B, N), got shape {tuple(weights.shape)}")
        if not weights.isfinite().all() or (weights < 0).any() or not (weights > 0).any(dim=-1).all():
            raise ValueError(
                "override weights must be finite and non-negative with at least one positive entry per sample"
            )
        self.weights = weights

    @classmethod
    def expert(cls, index: int, num_experts: int) -> "RouterOverride":
        """Run only expert `index`, with weight 1."""
        return cls.experts({index: 1.0}, num_experts)

    @classmethod
    def experts(cls, weights: dict[int, float], num_experts: int) -> "RouterOverride":
        """Run the given experts with the given weights, e.g. {3: 0.7, 5: 0.3}."""
        dense = torch.zeros(num_experts)
        for index, w in weights.items():
            if not 0 <= index < num_experts:
                raise ValueError(f"expert index {index} out of range [0, {num_experts})")
            dense[index] = w
        return cls(dense)

    @classmethod
    def per_sample(cls, indices: list[int] | torch.Tensor, num_experts: int) -> "RouterOverride":
        """One forced expert per batch element."""
        indices = torch.as_tensor(indices, dtype=torch.long)
        if indices.ndim != 1 or ((indices < 0) | (indices >= num_experts)).any():
            raise ValueError(f"per-sample expert indices must be a 1-D list in [0, {num_experts})")
        return cls(F.one_hot(indices, num_experts).float())

    def dense(self, leading_shape: torch.Size, num_experts: int, device: torch.device) -> torch.Tensor:
        """The override as (..., N) weights matching an input with leading dims `leading_shape`."""
        w = self.weights.to(device)
        if w.shape[-1] != num_experts:
            raise ValueError(f"override has {w.shape[-1]} experts, the layer has {num_experts}")
        if w.ndim == 1:
            return w.expand(*leading_shape, num_experts)
        if w.shape[0] != leading_shape[0]:
            raise ValueError(f"per-sample override has {w.shape[0]} rows, the batch has {leading_shape[0]}")
        return w.view(w.shape[0], *([1] * (len(leading_shape) - 1)), num_experts).expand(
            *leading_shape, num_experts
        )


def _mlp(dims: list[int], activation: str) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i in range(len(dims) - 1):
        layers.append(nn.Linear(dims[i], dims[i + 1]))
        if i < len(dims) - 2:
            layers.append(make_activation(activation, "moe.activation"))
    return nn.Sequential(*layers)


class DenseMlp(nn.Module):
    """One expert-shaped MLP d -> hidden -> d run on every row: the MoE layer without routing."""

    def __init__(self, dim: int, config: DenseMlpConfig):
        super().__init__()
        self.net = _mlp([dim, config.hidden_factor * dim, dim], config.activation)

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        return self.net(z)


class MoE(nn.Module):
    """Sparse top-k mixture of expert MLPs, applied independently to every observation step."""

    def __init__(self, dim: int, config: MoEConfig):
        super().__init__()
        self.config = config
        self.num_experts, self.top_k = config.num_experts, config.top_k
        hidden = config.expert_hidden_dim or 2 * dim
        if config.router == "linear":
            self.router = nn.Linear(dim, config.num_experts, bias=False)  # W_g, as in the paper
        else:
            self.router = _mlp([dim, hidden, config.num_experts], config.activation)
        self.experts = ExpertStack(config.num_experts, [dim, hidden, dim], config.activation)
        # experts taken out of routing (training/adaptive_moe.py prunes them); saved with the weights
        self.register_buffer("pruned", torch.zeros(config.num_experts, dtype=torch.bool))
        self.register_load_state_dict_pre_hook(_default_pruned)

    @property
    def active_experts(self) -> list[int]:
        return [i for i, p in enumerate(self.pruned.tolist()) if not p]

    def prune(self, experts: list[int]) -> None:
        """Take `experts` out of routing: the router gives them probability 0 from now on."""
        if len(set(self.active_experts) - set(experts)) <= self.top_k:
            raise ValueError(f"pruning {experts} would leave at most top_k = {self.top_k} experts")
        self.pruned[list(experts)] = True

    def forward(
        self, z: torch.Tensor, override: RouterOverride | None = None, few_rows: bool = False
    ) -> tuple[torch.Tensor, RoutingInfo]:
        """few_rows: at most FEW_ROWS (row, expert) assignments and no gradient, each selected
        expert runs on its rows directly (the sampler's batch-1 path: ~4x fewer kernels than the
        packed dispatch); the same sums, to float rounding."""
        with full_precision(z.device):  # the choice of experts and the auxiliary losses in float32
            logits = self.router(z.float()).masked_fill(
                self.pruned, float("-inf")
            )  # a no-op until one is pruned
            probs = logits.softmax(dim=-1)
        if override is None:
            weights, indices = probs.topk(self.top_k, dim=-1)
            if self.config.renormalize:
                weights = weights / weights.sum(dim=-1, keepdim=True)
        else:
            forced = override.dense(z.shape[:-1], self.num_experts, z.device)
            k = int((forced > 0).sum(dim=-1).max())
            weights, indices = forced.topk(k, dim=-1)
        use_rows = few_rows and indices.numel() <= FEW_ROWS and not torch.is_grad_enabled()
        out = (self._dispatch_rows if use_rows else self._dispatch)(z, indices, weights)
        return out, RoutingInfo(logits, probs, indices, weights, overridden=override is not None)

    def _dispatch(self, z: torch.Tensor, indices: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
        """Sum of the selected experts' outputs, weighted, with a fixed number of kernels: the
        (row, slot) assignments are sorted by expert and packed into an (N, capacity, d) tensor,
        every expert layer is one batched matmul over it, and the outputs are scattered back.
        Only assigned rows are computed (plus padding up to the busiest expert); an expert no row
        selected gets a zero gradient. CPU, one thread, d = 29, 16 experts, top-2: 2-2.5x faster
        than one matmul per expert or all experts on every row (docs/architecture.md)."""
        flat_z = z.reshape(-1, z.shape[-1])
        rows, k = flat_z.shape[0], indices.shape[-1]
        expert = indices.reshape(-1)
        row = torch.arange(rows, device=z.device).repeat_interleave(k)
        weight = weights.reshape(-1).to(flat_z.dtype)
        expert, order = expert.sort(stable=True)
        row, weight = row[order], weight[order]
        counts = torch.bincount(expert, minlength=self.num_experts)
        slot = torch.arange(expert.numel(), device=z.device) - (counts.cumsum(0) - counts)[expert]
        capacity, d = int(counts.max()), flat_z.shape[-1]
        packed_row = expert * capacity + slot  # each assignment's row in the (N * capacity, d) packing
        h = flat_z.new_zeros(self.num_experts * capacity, d).index_copy(
            0, packed_row, flat_z.index_select(0, row)
        )
        h = self.experts.packed(h.view(self.num_experts, capacity, d))
        h = h.reshape(-1, h.shape[-1]).index_select(
            0, packed_row
        )  # index_select: ~2x faster than h[expert, slot]
        out = flat_z.new_zeros(flat_z.shape).index_add(0, row, h * weight.unsqueeze(-1))
        return out.view(z.shape)

    def _dispatch_rows(self, z: torch.Tensor, indices: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
        """_dispatch for a few rows: one call per selected expert on the rows that chose it,
        summed in expert order as _dispatch sums them."""
        flat_z = z.reshape(-1, z.shape[-1])
        k = indices.shape[-1]
        expert = indices.reshape(-1)
        weight = weights.reshape(-1).to(flat_z.dtype)
        out = torch.zeros_like(flat_z)
        for e in sorted(set(expert.tolist())):
            slots = (expert == e).nonzero().flatten()
            rows = slots // k
            out.index_add_(0, rows, self.experts.one(e, flat_z[rows]) * weight[slots].unsqueeze(-1))
        return out.view(z.shape)


def _default_pruned(module: MoE, state_dict: dict, prefix: str, *args) -> None:
    default_pruned(state_dict, prefix, module.num_experts)


class ExpertStack(nn.Module):
    """N expert MLPs of the same shape, stored stacked: layer l's weights of all experts are one
    (N, out, in) parameter `weight_l` and one (N, out) `bias_l`.

    Stored stacked rather than as N modules so that the packed dispatch needs no per-step
    `torch.stack` (and its backward split), and the optimiser and EMA visit 2 tensors per layer
    instead of 2N. Initialised expert by expert exactly as N `nn.Linear` stacks would be (the
    same random draws in the same order), and checkpoints written with the per-expert layout
    (`experts.<i>.<j>.weight`) load into it.
    """

    def __init__(self, num_experts: int, dims: list[int], activation: str):
        super().__init__()
        self.num_experts, self.num_layers = num_experts, len(dims) - 1
        experts = [_mlp(dims, activation) for _ in range(num_experts)]  # the per-expert init, draw for draw
        for layer in range(self.num_layers):
            linear = [e[2 * layer] for e in experts]
            self.register_parameter(
                f"weight_{layer}", nn.Parameter(torch.stack([m.weight.detach() for m in linear]))
            )
            self.register_parameter(
                f"bias_{layer}", nn.Parameter(torch.stack([m.bias.detach() for m in linear]))
            )
        self.activation = make_activation(activation, "moe.activation")
        self.register_load_state_dict_pre_hook(_stack_per_expert_keys)

    def layer(self, index: int) -> tuple[torch.Tensor, torch.Tensor]:
        return getattr(self, f"weight_{index}"), getattr(self, f"bias_{index}")

    def packed(self, h: torch.Tensor) -> torch.Tensor:
        """(N, rows, in) -> (N, rows, out): expert i's MLP on h[i], one batched matmul per layer."""
        for index in range(self.num_layers):
            weight, bias = self.layer(index)
            h = torch.baddbmm(bias.unsqueeze(1), h, weight.transpose(1, 2))
            if index < self.num_layers - 1:
                h = self.activation(h)
        return h

    def one(self, expert: int, x: torch.Tensor) -> torch.Tensor:
        """Expert `expert`'s MLP on x (..., in)."""
        for index in range(self.num_layers):
            weight, bias = self.layer(index)
            x = F.linear(x, weight[expert], bias[expert])
            if index < self.num_layers - 1:
                x = self.activation(x)
        return x

    def parameters_per_expert(self) -> int:
        return sum(p[0].numel() for p in self.parameters())


def _stack_per_expert_keys(module: ExpertStack, state_dict: dict, prefix: str, *args) -> None:
    stack_per_expert_keys(state_dict, prefix)


def load_balance_loss(routing: RoutingInfo, fraction: str = "argmax") -> torch.Tensor:
    """L_load = N * sum_i f_i * P_i over all routed samples (paper Eq. 4).

    f_i: share of samples whose argmax expert is i ("argmax", the paper) or share of top-k
    assignments that went to i ("topk", the official code). P_i: mean router probability.
    f is a count and carries no gradient; the gradient flows through P.
    """
    probs = routing.probs.reshape(-1, routing.num_experts)
    n = routing.num_experts
    if fraction == "argmax":
        f = F.one_hot(probs.argmax(dim=-1), n).float().mean(dim=0)
    elif fraction == "topk":
        chosen = routing.indices.reshape(-1, routing.indices.shape[-1])
        f = F.one_hot(chosen, n).float().sum(dim=(0, 1)) / chosen.numel()
    else:
        raise ValueError(f"fraction must be 'argmax' or 'topk', got {fraction!r}")
    # N counts the experts the router may pick (pruned ones have -inf logits): 1 is the floor
    active = torch.isfinite(routing.logits.reshape(-1, n)[0]).sum()
    return active * torch.sum(f.detach() * probs.mean(dim=0))


def entropy_loss(routing: RoutingInfo) -> torch.Tensor:
    """L_entropy = -mean_t sum_i p_ti log(p_ti + eps): low when each sample picks one expert."""
    probs = routing.probs.reshape(-1, routing.num_experts)
    return -(probs * torch.log(probs + ENTROPY_EPS)).sum(dim=-1).mean()


def expert_usage(routing: RoutingInfo) -> torch.Tensor:
    """(N,) each expert's share of the top-k assignments the layer ran (sums to 1; no gradient)."""
    chosen = routing.indices.reshape(-1)
    return torch.bincount(chosen, minlength=routing.num_experts).float() / max(1, chosen.numel())
