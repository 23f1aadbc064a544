"""What every controller shares: turning "run this subtask" or "run this expert" into a
`RouterOverride`, and a per-episode log of what was commanded and of every fallback to the router.

A controller is the `controller` hook of `moedp.evaluation.loop`: `reset(env_index, info)` at every
episode start, `override(env_index, obs, info) -> RouterOverride | None` at every policy call.
Subclasses implement `choose(env_index, obs, info) -> Command | None` (None: the router decides).

How a subtask becomes experts (`expert_choice`):
- "shares": the skill map's experts for the subtask, at most top_k of them, weighted by their
  share of the subtask's demo steps. Fixed for the whole subtask.
- "masked": the router itself chooses, but only among the skill map's experts for the subtask
  (the other experts' logits are masked out before the softmax and top-k). A subtask carried
  by several phase experts (approach, grasp, lift) then still switches between them.
- "masked_top1": as "masked", but only the router's best expert among them, with weight 1:
  the trained router is nearly one-hot (top-1 probability ~1.0 on pick_two_cubes), so a forced
  mixture of two experts is a condition the denoiser never saw (docs/control.md).

`context` (a `moedp.control.context.DemoContext`, or None for the real observation): while a
subtask is commanded, objects whose subtasks are in a state its demos never had are shown to
the policy as in the subtask's nearest demo step (`observation_view`; the masked router reads
the same view).
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np
import torch

from moedp.control.order import EXPERT_CHOICES, ControlError
from moedp.policy.moe import RouterOverride


@dataclass(frozen=True)
class Command:
    """Run subtask `subtask` (0-based) with the experts the skill map gives it, or expert `expert`."""

    subtask: int | None = None
    expert: int | None = None

    def label(self, subtask_names: Sequence[str]) -> str:
        return subtask_names[self.subtask] if self.subtask is not None else f"e{self.expert}"


@dataclass
class EpisodeLog:
    fallbacks: Counter = field(default_factory=Counter)  # why the router was left in charge: count
    commands: list[dict] = field(default_factory=list)  # each change of command: step, command
    forced_calls: int = 0
    queries: int = 0  # questions put to an outside agent (the VLM)

    def to_json(self) -> dict:
        return {
            "fallbacks": dict(self.fallbacks),
            "forced_calls": self.forced_calls,
            "queries": self.queries,
            "commands": self.commands,
        }


class SkillController:
    """Base class. `skills` is a `moedp.skills.skill_map.SkillMap`; `order` the commanded subtask
    indices; `max_experts` caps how many of a subtask's experts are forced at once (the policy's
    top_k, so the forced mixture looks like one the router produced in training); `policy` (the
    DiffusionPolicy) is needed for expert_choice="masked" only."""

    name = "controller"
    frame_request: tuple[str, int] | None = None  # ask evaluate for info["frame"]

    def __init__(
        self,
        skills,
        order: Sequence[int],
        max_experts: int,
        expert_choice: str = "shares",
        policy=None,
        context=None,
    ):
        if max_experts < 1:
            raise ControlError(f"max_experts must be >= 1, got {max_experts}")
        if expert_choice not in EXPERT_CHOICES:
            raise ControlError(
                f"--expert-choice {expert_choice!r}: expected one of {', '.join(EXPERT_CHOICES)}"
            )
        if expert_choice.startswith("masked") and getattr(policy, "moe", None) is None:
            raise ControlError(
                f"--expert-choice {expert_choice} needs the MoE-DP policy (its router); none was given"
            )
        self.skills, self.order, self.max_experts = skills, list(order), max_experts
        self.expert_choice, self.policy, self.context = expert_choice, policy, context
        self._views: dict[int, Callable[[dict], dict] | None] = {}  # env slot -> this call's view
        self._context_choice: dict[int, tuple] = {}  # env slot -> ((subtask, replaced), ContextChoice | None)
        self.subtask_names = list(skills.subtask_names)
        self.num_experts = skills.num_experts
        self.logs: dict[int, EpisodeLog] = {}
        self._episode: dict[int, int] = {}  # env slot -> episode index
        self._last: dict[int, Command | None] = {}
        for i in self.order:  # fail before the rollouts, not in the middle of them
            self.subtask_experts(i)

    # --- the evaluate hook -------------------------------------------------------------------
    def reset(self, env_index: int, info: dict) -> None:
        self._episode[env_index] = info["episode_index"]
        self.logs[info["episode_index"]] = EpisodeLog()
        self._last[env_index] = None
        self._views[env_index] = None
        self._context_choice.pop(env_index, None)
        self.start_episode(env_index, info)

    def override(self, env_index: int, obs: dict, info: dict) -> RouterOverride | None:
        command = self.choose(env_index, obs, info)
        log = self.logs[self._episode[env_index]]
        if command != self._last[env_index]:
            label = command.label(self.subtask_names) if command is not None else "router"
            log.commands.append(
                {"step": info.get("step"), "subtask_index": int(info["subtask_index"]), "command": label}
            )
            self._last[env_index] = command
        self._views[env_index] = None
        if command is None:
            return None
        log.forced_calls += 1
        if command.expert is not None:
            return RouterOverride.expert(command.expert, self.num_experts)
        if self.context is not None:
            obs = self._show_demo_context(env_index, command.subtask, obs, info)
        if self.expert_choice.startswith("masked"):
            return self.masked_router(command.subtask, obs)
        return self.subtask_override(command.subtask)

    def _show_demo_context(self, env_index: int, subtask: int, obs: dict, info: dict) -> dict:
        """Choose the demo context once per command (again if the replaced objects change), so
        the objects shown stay where they are while the gripper moves; returns the shown obs."""
        done = info["subtasks_done"]
        key = (subtask, tuple(o.name for o in self.context.replaced(subtask, done)))
        cached = self._context_choice.get(env_index)
        if cached is None or cached[0] != key:
            cached = self._context_choice[env_index] = (key, self.context.choose(obs, subtask, done))
        choice = cached[1]
        self._views[env_index] = lambda o: self.context.apply(o, choice)
        return self.context.apply(obs, choice)

    def observation_view(self, env_index: int) -> Callable[[dict], dict] | None:
        """What the policy is shown at this call (the evaluate hook; None: the real observations)."""
        return self._views.get(env_index)

    # --- for subclasses ----------------------------------------------------------------------
    def start_episode(self, env_index: int, info: dict) -> None:
        """Per-episode set-up of a subclass (called by reset)."""

    def choose(self, env_index: int, obs: dict, info: dict) -> Command | None:
        raise NotImplementedError

    def fallback(self, env_index: int, reason: str) -> None:
        """Record that the router decides this call because of `reason` (e.g. "timeout")."""
        self.logs[self._episode[env_index]].fallbacks[reason] += 1

    def subtask_experts(self, subtask: int) -> dict[int, float]:
        """{expert: share} the skill map gives the subtask, largest first."""
        shares = self.skills.shares_for(subtask)
        if not shares:
            raise ControlError(
                f"the skill map has no expert for subtask {self.subtask_names[subtask]!r} "
                f"(no routed demo step was labelled with it); rebuild it with more demos"
            )
        return shares

    def subtask_override(self, subtask: int) -> RouterOverride:
        """expert_choice "shares": the subtask's experts (at most max_experts), weighted by share."""
        shares = dict(list(self.subtask_experts(subtask).items())[: self.max_experts])
        total = sum(shares.values())
        return RouterOverride.experts({e: s / total for e, s in shares.items()}, self.num_experts)

    def masked_router(self, subtask: int, obs: dict) -> RouterOverride:
        """expert_choice "masked": the router's top-k on the latest observation, among the subtask's
        experts only (as evaluate records routing: at the last observation step); "masked_top1":
        the best of them alone."""
        policy = self.policy
        allowed = list(self.subtask_experts(subtask))
        device = next(policy.parameters()).device
        batch = {
            key: torch.from_numpy(np.asarray(value)[None, None]).to(device) for key, value in obs.items()
        }
        batch = {key: value.float() if value.is_floating_point() else value for key, value in batch.items()}
        with torch.no_grad():
            logits = policy.moe.router(policy.encoder(batch, policy.normalizer))[0, -1].float().cpu()
        masked = torch.full_like(logits, float("-inf"))
        masked[allowed] = logits[allowed]
        if self.expert_choice == "masked_top1":
            return RouterOverride.expert(int(masked.argmax()), self.num_experts)
        weights, indices = masked.softmax(-1).topk(min(policy.moe.top_k, len(allowed)))
        if policy.moe.config.renormalize:
            weights = weights / weights.sum()
        return RouterOverride.experts(dict(zip(indices.tolist(), weights.tolist())), self.num_experts)
