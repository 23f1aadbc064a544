"""Kitchen Cleanup: open the drawer, put the hammer in it, close it, then put the pot away
from the stove onto the cabinet.

The scene of Hammer Cleanup (cabinet at the back left, drawer towards the robot, hammer at the
front right) plus the stove of the Kitchen task at the back right, with the pot on its hob,
handles pointing front and back. (At the far left the cabinet hid the pot from the agentview
camera; at the back right the pot is in a lower corner of that image, partly cut off.) The
expert does the drawer and the hammer as in Hammer Cleanup, then carries the pot by its front
handle onto the cabinet top. Disturbable: the hammer.
"""

from __future__ import annotations

import numpy as np

from moedp.sim.fixtures import Drawer
from moedp.sim.kitchenware import PotObject, StoveObject, resting_on
from moedp.sim.registry import register
from moedp.sim.task import Fixture, Movable, Placement, Subtask
from moedp.sim.tasks.drawer_common import CLOSED, DRAWER
from moedp.sim.tasks.hammer_cleanup import HammerCleanup
from moedp.sim.tasks.kitchen_common import POT, carry_pot

STOVE = "stove"
# back right, behind the hammer's spots (the hammer is drawn again if it comes too close)
STOVE_POS = (0.2, -0.27, 0.0)
HANDLE_SIDE = (-1.0, 0.0)  # the expert holds the pot by the handle nearer the robot
SHELF_SPOT = np.array([0.03, 0.0])  # where on the cabinet top (cabinet frame) the pot goes
# the pot's centre must be this far inside the cabinet top's edges (cabinet frame, x and y):
# the pot's body (radius 5.5 cm) stands on the top, its handles may stick out
SHELF_HALF = np.array([0.13 - 0.055, 0.14 - 0.055])


@register
class KitchenCleanup(HammerCleanup):
    name = "kitchen_cleanup"
    description = (
        "Open the drawer, put the hammer in it, close the drawer, "
        "put the pot from the stove onto the cabinet."
    )
    horizon = 900

    def movables(self) -> list[Movable]:
        # on the hob (2 cm behind the stove's middle), handles within 11 deg of front-back
        on_hob = Placement(x=(0.015, 0.025), y=(-0.005, 0.005), yaw=(-0.2, 0.2), on=STOVE)
        # the pot first: its spot is fixed by the stove, and the hammer keeps clear of it
        return [Movable(POT, PotObject, on_hob), *super().movables()]

    def fixtures(self) -> list[Fixture]:
        return [*super().fixtures(), Fixture(STOVE, StoveObject, STOVE_POS)]

    def pot_on_cabinet(self, world, settled: bool = True) -> bool:
        """The pot stands on the cabinet top, its body wholly on it, and is not held."""
        rot = world.rotation(DRAWER)
        local = rot.T @ (world.pos(POT) - world.pos(DRAWER))
        on_top = bool(np.all(np.abs(local[:2]) <= SHELF_HALF))
        return on_top and resting_on(world, POT, Drawer(DRAWER).top_z(world), settled=settled)

    def build_subtasks(self) -> list[Subtask]:
        return [
            *super().build_subtasks(),
            # latched: a pot still rocking after the drop stays put away; lifting it undoes it
            Subtask(
                "pot_on_cabinet",
                achieved=self.pot_on_cabinet,
                lost=lambda w: not self.pot_on_cabinet(w, settled=False),
            ),
        ]

    def success(self, world, done) -> bool:
        drawer_done = Drawer(DRAWER).opening(world) < CLOSED and self.in_drawer(world)
        return drawer_done and done[-1]  # the pot put away (and come to rest there)

    def make_expert(self, world, seed, output_max):
        expert = super().make_expert(world, seed, output_max)
        drawer = Drawer(DRAWER)

        def shelf_spot(w):
            rot = w.rotation(DRAWER)
            return w.pos(DRAWER) + rot @ np.array([*SHELF_SPOT, Drawer.CABINET_TOP_Z])

        expert.skills.append(carry_pot(shelf_spot, self.pot_on_cabinet, drawer.top_z, HANDLE_SIDE))
        return expert
