"""Kitchen: switch the stove on, put the pot on the stove, put the bread cube in the pot,
move the pot to the serving board, switch the stove off.

Layout (seen from the robot): the stove at the back left, its rocker switch towards the robot;
the serving board at the back right; the pot at the front middle, handles roughly left-right;
the bread cube at the front right. The expert presses the switch's "on" half, carries the pot
by its right handle (fingers closing across it) onto the hob, drops the bread into the pot
from above the rim, carries the pot on to the board and presses the switch's "off" half.
Disturbable: the bread cube and the pot.
"""

from __future__ import annotations

import numpy as np

from moedp.sim.kitchenware import (
    BREAD_HALF,
    Pot,
    PotObject,
    ServingBoard,
    ServingBoardObject,
    Stove,
    StoveObject,
    bread_cube,
)
from moedp.sim.primitives import Expert, PickPlace, Press, Servo
from moedp.sim.registry import register
from moedp.sim.task import Fixture, Movable, Placement, Subtask, Task
from moedp.sim.tasks.kitchen_common import POT, Until, carry_pot

STOVE = "stove"
BOARD = "serving_board"
BREAD = "bread"
STOVE_POS = (0.1, 0.17, 0.0)  # stove bottom centre on the table top
BOARD_POS = (0.1, -0.18, 0.0)
HANDLE_SIDE = (0.0, -1.0)  # the expert holds the pot by its right-hand handle


@register
class Kitchen(Task):
    name = "kitchen"
    description = (
        "Switch the stove on, put the pot on the stove, put the bread in the pot, "
        "move the pot to the serving board, switch the stove off."
    )
    horizon = 900
    disturbance_objects = (BREAD, POT)

    def movables(self) -> list[Movable]:
        return [
            # handles within 15 deg of left-right, so the right one is clear of the robot's arm
            Movable(
                POT,
                PotObject,
                Placement(x=(-0.1, -0.04), y=(-0.03, 0.03), yaw=(np.pi / 2 - 0.25, np.pi / 2 + 0.25)),
            ),
            Movable(BREAD, bread_cube, Placement(x=(-0.1, 0.0), y=(-0.3, -0.15))),
        ]

    def fixtures(self) -> list[Fixture]:
        return [Fixture(STOVE, StoveObject, STOVE_POS), Fixture(BOARD, ServingBoardObject, BOARD_POS)]

    # --- predicates -------------------------------------------------------------------
    def bread_in_pot(self, world) -> bool:
        return Pot(POT).contains(world, world.pos(BREAD)) and not world.is_grasped(BREAD)

    def pot_on_stove(self, world) -> bool:
        return Stove(STOVE).holds(world, POT)

    def served(self, world) -> bool:
        return ServingBoard(BOARD).holds(world, POT)

    def pot_back_on_table(self, world) -> bool:
        """The pot stands on the table top itself (neither on the stove nor on the board)."""
        return world.pos(POT)[2] < world.table_top + 0.005 and not world.is_grasped(POT)

    def build_subtasks(self) -> list[Subtask]:
        stove = Stove(STOVE)
        return [
            # latched: switching off before the pot is served undoes it
            Subtask("stove_on", achieved=stove.is_on, lost=lambda w: stove.is_off(w) and not self.served(w)),
            # latched: stays done when the pot moves on to the board
            Subtask("pot_on_stove", achieved=self.pot_on_stove, lost=self.pot_back_on_table),
            Subtask("bread_in_pot", achieved=self.bread_in_pot),
            # latched: a pot still rocking after the drop stays served; lifting it undoes it
            Subtask(
                "pot_served",
                achieved=self.served,
                lost=lambda w: not ServingBoard(BOARD).holds(w, POT, settled=False),
            ),
            Subtask("stove_off", achieved=lambda w: stove.is_off(w) and self.served(w)),
        ]

    # --- expert -----------------------------------------------------------------------
    def make_expert(self, world, seed, output_max) -> Expert:
        stove, pot, board = Stove(STOVE), Pot(POT), ServingBoard(BOARD)
        switch_clearance = stove.top_z  # the switch is the tallest thing on the table

        def bread_release(w):
            """Grip-site position holding the bread 1.2 cm above the pot's rim, over its axis."""
            target = pot.rim_centre(w) + np.array([0.0, 0.0, BREAD_HALF + 0.012])
            if w.is_grasped(BREAD):
                target += w.eef_pos - w.pos(BREAD)
            return target

        skills = [
            Press(
                stove.on_point,
                finished=lambda w: stove.is_on(w) or self.served(w),
                clearance=switch_clearance,
            ),
            Until(
                carry_pot(stove.hob_centre, self.pot_on_stove, switch_clearance, HANDLE_SIDE),
                finished=lambda w: (
                    (self.pot_on_stove(w) and not w.is_grasped(POT)) or self.bread_in_pot(w) or self.served(w)
                ),
            ),
            PickPlace(
                BREAD,
                bread_release,
                placed=lambda w: pot.contains(w, w.pos(BREAD)),
                clearance=lambda w: pot.rim_centre(w)[2] + BREAD_HALF + 0.012,
            ),
            carry_pot(board.centre, self.served, switch_clearance, HANDLE_SIDE),
            Press(stove.off_point, finished=stove.is_off, clearance=switch_clearance),
        ]
        return Expert(world, skills, Servo(output_max), seed)
