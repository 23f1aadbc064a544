"""What every controller shares: turning "run this subtask" or "run this expert" into a
`RouterOverride`, and a per-episode log of what was commanded and of every fallback to the router.

A controller is the `controller` hook of `moedp.evaluate`: `reset(env_index, info)` at every
episode start, `override(env_index, obs, info) -> RouterOverride | None` at every policy call.
Subclasses implement `choose(env_index, obs, info) -> Command | None` (None: the router decides).
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from typing import Sequence

from moedp.control.order import ControlError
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
        return {"fallbacks": dict(self.fallbacks), "forced_calls": self.forced_calls, "queries": self.queries,
                "commands": self.commands}


class SkillController:
    """Base class. `skills` is a `moedp.analysis.skills.SkillMap`; `order` the commanded subtask
    indices; `max_experts` caps how many of a subtask's experts are forced at once (the policy's
    top_k, so the forced mixture looks like one the router produced in training)."""

    name = "controller"
    frame_request: tuple[str, int] | None = None  # ask evaluate for info["frame"]

    def __init__(self, skills, order: Sequence[int], max_experts: int):
        if max_experts < 1:
            raise ControlError(f"max_experts must be >= 1, got {max_experts}")
        self.skills, self.order, self.max_experts = skills, list(order), max_experts
        self.subtask_names = list(skills.subtask_names)
        self.num_experts = skills.num_experts
        self.logs: dict[int, EpisodeLog] = {}
        self._episode: dict[int, int] = {}  # env slot -> episode index
        self._last: dict[int, Command | None] = {}
        for i in self.order:  # fail before the rollouts, not in the middle of them
            self.subtask_override(i)

    # --- the evaluate hook -------------------------------------------------------------------
    def reset(self, env_index: int, info: dict) -> None:
        self._episode[env_index] = info["episode_index"]
        self.logs[info["episode_index"]] = EpisodeLog()
        self._last[env_index] = None
        self.start_episode(env_index, info)

    def override(self, env_index: int, obs: dict, info: dict) -> RouterOverride | None:
        command = self.choose(env_index, obs, info)
        log = self.logs[self._episode[env_index]]
        if command != self._last[env_index]:
            label = command.label(self.subtask_names) if command is not None else "router"
            log.commands.append({"step": info.get("step"), "subtask_index": int(info["subtask_index"]),
                                 "command": label})
            self._last[env_index] = command
        if command is None:
            return None
        log.forced_calls += 1
        return self.subtask_override(command.subtask) if command.subtask is not None \
            else RouterOverride.expert(command.expert, self.num_experts)

    # --- for subclasses ----------------------------------------------------------------------
    def start_episode(self, env_index: int, info: dict) -> None:
        """Per-episode set-up of a subclass (called by reset)."""

    def choose(self, env_index: int, obs: dict, info: dict) -> Command | None:
        raise NotImplementedError

    def fallback(self, env_index: int, reason: str) -> None:
        """Record that the router decides this call because of `reason` (e.g. "timeout")."""
        self.logs[self._episode[env_index]].fallbacks[reason] += 1

    def subtask_override(self, subtask: int) -> RouterOverride:
        """The skill map's experts for the subtask (at most max_experts), weighted by their share."""
        shares = dict(list(self.skills.shares_for(subtask).items())[: self.max_experts])
        if not shares:
            raise ControlError(f"the skill map has no expert for subtask {self.subtask_names[subtask]!r} "
                               f"(no routed demo step was labelled with it); rebuild it with more demos")
        total = sum(shares.values())
        return RouterOverride.experts({e: s / total for e, s in shares.items()}, self.num_experts)
