"""The oracle: the reproducible stand-in for the paper's human operator (Table 3, Human_Control).

It reads the simulator's subtask state (`info["subtasks_done"]`) and, at every policy call, forces
the experts that the skill map assigns to the first subtask of the commanded order that is not
done yet. When every subtask is done the router decides again.
"""

from __future__ import annotations

from moedp.control.base import Command, SkillController
from moedp.control.order import next_unfinished


class OracleController(SkillController):
    name = "oracle"

    def choose(self, env_index: int, obs: dict, info: dict) -> Command | None:
        subtask = next_unfinished(self.order, info["subtasks_done"])
        return Command(subtask=subtask) if subtask is not None else None


def build(setup) -> OracleController:
    """The registered builder (moedp.control.registry)."""
    return OracleController(setup.skills, setup.order, setup.max_experts, **setup.choice)
