"""Loading what older versions of moedp wrote: policy weights and training optimiser states of
earlier layouts, brought to the current one before they are checked and loaded (policy
checkpoints themselves: moedp.policy.checkpoint).

- weights saved before experts could be pruned have no `moe.pruned` buffer: none is pruned;
- weights saved before `ExpertStack` hold one tensor per expert (`experts.<i>.<j>.weight`),
  and optimiser states one entry per expert tensor: both are stacked.
"""

from __future__ import annotations

import re

import torch
from torch import nn


def default_pruned(state_dict: dict, prefix: str, num_experts: int) -> dict:
    """Weights saved before pruning existed have no `pruned` buffer: none is pruned."""
    state_dict.setdefault(prefix + "pruned", torch.zeros(num_experts, dtype=torch.bool))
    return state_dict


_PER_EXPERT_KEY = re.compile(r"^(.*experts\.)(\d+)\.(\d+)\.(weight|bias)$")


def stack_per_expert_keys(state_dict: dict, prefix: str = "") -> dict:
    """Checkpoint keys of the per-expert layout (`...experts.<i>.<j>.weight`: an nn.ModuleList of
    nn.Sequential, as MoE-DP weights were written before ExpertStack) -> the stacked keys
    (`...experts.weight_<j // 2>`), in place; keys outside `prefix` and stacked keys are left alone."""
    groups: dict[tuple[str, int, str], dict[int, str]] = {}
    for key in list(state_dict):
        match = _PER_EXPERT_KEY.match(key)
        if match and key.startswith(prefix):
            stem, expert, position, kind = match.groups()
            groups.setdefault((stem, int(position) // 2, kind), {})[int(expert)] = key
    for (stem, layer, kind), keys in groups.items():
        state_dict[f"{stem}{kind}_{layer}"] = torch.stack([state_dict.pop(keys[i]) for i in sorted(keys)])
    return state_dict


def stack_per_expert_optimizer_state(optimizer_state: dict, model: nn.Module) -> dict:
    """An optimiser state saved for the per-expert layout (one entry per expert tensor, in
    nn.ModuleList order: expert 0's weight and bias of each layer, then expert 1's ...) -> one
    entry per stacked tensor of `model`, so that a run started before ExpertStack resumes exactly.
    Returned unchanged when it already has one entry per parameter of `model`."""
    from moedp.policy.moe import ExpertStack  # here: moe.py imports this module for its load hooks

    params = list(model.parameters())
    groups = optimizer_state["param_groups"]
    if len(groups) != 1 or len(groups[0]["params"]) == len(params):
        return optimizer_state
    stacked = {
        id(p): (stack, position)
        for stack in model.modules()
        if isinstance(stack, ExpertStack)
        for position, p in enumerate(stack.parameters())
    }  # position 2l: weight_l, 2l + 1: bias_l
    new_to_old: list[list[int]] = []
    old = 0
    for p in params:
        if id(p) not in stacked:
            new_to_old.append([old])
            old += 1
            continue
        stack, position = stacked[id(p)]
        per_expert = 2 * stack.num_layers
        if position == 0:
            block, old = old, old + stack.num_experts * per_expert
        new_to_old.append([block + i * per_expert + position for i in range(stack.num_experts)])
    if old != len(groups[0]["params"]):
        raise ValueError(
            f"the optimiser state has {len(groups[0]['params'])} tensors; this model has "
            f"{len(params)}, or {old} in the per-expert layout"
        )
    state = {}
    for new, olds in enumerate(new_to_old):
        entries = [optimizer_state["state"][i] for i in olds if i in optimizer_state["state"]]
        if len(entries) == len(olds):  # tensors without optimiser state yet stay without
            state[new] = {
                key: torch.stack([e[key] for e in entries]) if len(olds) > 1 and value.ndim else value
                for key, value in entries[0].items()
            }
    return {"state": state, "param_groups": [{**groups[0], "params": list(range(len(params)))}]}
