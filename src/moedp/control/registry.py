"""The controllers `moedp control --controller NAME` runs.

A new controller is one module and one line in CONTROLLERS: the module holds a
`SkillController` subclass (its `choose` names the subtask whose experts to force at a policy
call) and `build(setup: ControllerSetup) -> SkillController`. Modules are imported only when
chosen, so the names are known without torch (they are the command's choices).
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

# name -> module defining build(setup)
CONTROLLERS: dict[str, str] = {
    "oracle": "moedp.control.oracle",  # reads the simulator's subtask state (the reproducible operator)
    "terminal": "moedp.control.terminal",  # a person types the subtask
    "vlm": "moedp.control.vlm",  # an OpenAI-compatible vision-language model, two stages
}


@dataclass
class ControllerSetup:
    """What a controller may need to be built; `options` holds the command's controller-specific
    options (frame, vlm_url, ...), `report` collects what it adds to control.json."""

    skills: Any  # moedp.skills.skill_map.SkillMap
    order: list[int]
    max_experts: int
    policy: Any  # the DiffusionPolicy being steered
    run: Path
    task: str
    out: Path
    expert_choice: str = "shares"
    context: Any = None  # a moedp.control.context.DemoContext (`--context demo`) or None
    options: dict[str, Any] = field(default_factory=dict)
    report: dict[str, Any] = field(default_factory=dict)

    @property
    def choice(self) -> dict[str, Any]:
        """The SkillController keyword arguments every controller passes on."""
        return {"expert_choice": self.expert_choice, "policy": self.policy, "context": self.context}


def build_controller(name: str, setup: ControllerSetup):
    if name not in CONTROLLERS:
        raise ValueError(f"controller {name!r}: expected one of {', '.join(CONTROLLERS)}")
    return importlib.import_module(CONTROLLERS[name]).build(setup)
