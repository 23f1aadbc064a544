"""What Kitchen and Kitchen Cleanup share: carrying the pot by a handle, and a skill whose
goal is given from outside.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from moedp.sim.kitchenware import Pot
from moedp.sim.primitives import Expert, PickPlace, Skill, nearest_symmetric_yaw
from moedp.sim.task import Predicate
from moedp.sim.tasks.drawer_common import PREFERRED_YAW

POT = "pot"
DROP = 0.008  # m above its goal surface where the pot's bottom is let go


class Until(Skill):
    """Runs ``skill`` until ``finished(world)``, instead of until the skill's own goal.

    A `PickPlace` of the pot is "done" only while the pot is not held, so a later skill that
    carries the pot on would wake the earlier one up again; the task says when a stage is over
    for good (e.g. the pot on the stove is done once the bread is in it).
    """

    def __init__(self, skill: Skill, finished: Predicate):
        self.skill, self.finished = skill, finished

    def done(self, world) -> bool:
        return self.finished(world)

    def act(self, expert: Expert) -> np.ndarray:
        return self.skill.act(expert)

    def reset(self) -> None:
        self.skill.reset()


def carry_pot(goal: Callable, placed: Predicate, clearance: Callable, toward) -> PickPlace:
    """`PickPlace` of the pot by the handle pointing most along ``toward`` (world x, y),
    fingers closing across the handle, letting go with the pot's bottom `DROP` m above
    ``goal(world)`` (a world point on the goal surface under the pot's centre).

    ``clearance(world)`` is the height of the tallest obstacle on the way; the pot hangs
    `Pot.HANDLE_Z` below the fingers, so the hand keeps that much (and 1 cm) above it.
    """
    pot = Pot(POT)

    def release(w):
        target = goal(w) + np.array([0.0, 0.0, DROP])
        if w.is_grasped(POT):
            return target + (w.eef_pos - w.pos(POT))
        # let go: stay where the handle will be, not where the pot's bottom goes
        return target + (pot.handle_point(w, toward) - w.pos(POT))

    def grasp_yaw(w, e):
        return nearest_symmetric_yaw(pot.handle_heading(w) + np.pi / 2, PREFERRED_YAW, np.pi)

    return PickPlace(
        POT,
        release,
        placed,
        clearance=lambda w: clearance(w) + Pot.HANDLE_Z + 0.01,
        grasp_point=lambda w: pot.handle_point(w, toward),
        grasp_yaw=grasp_yaw,
    )
