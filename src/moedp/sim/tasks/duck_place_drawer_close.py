"""Duck Place Drawer Close (the paper's real-robot task, simulated): put the toy duck into the
bowl, then close the open drawer.

The cabinet (the drawer fixture of the drawer tasks) stands at the back left with its drawer
pulled out 18 cm at reset; the bowl and the duck stand at the front right, clear of the open
drawer (y <= -0.06 m: the hand, ~20 cm along the finger axis, then keeps off the drawer's
walls). The expert grasps the duck's body behind the head, drops it into the bowl, pinches
the drawer's knob and pushes the drawer shut. Disturbable: the duck.
"""

from __future__ import annotations

import numpy as np

from moedp.sim.fixtures import Drawer, DrawerObject
from moedp.sim.primitives import Expert, Servo, nearest_symmetric_yaw
from moedp.sim.registry import register
from moedp.sim.tableware import Bowl, BowlObject, DuckObject
from moedp.sim.task import Fixture, Movable, Placement, Subtask, Task
from moedp.sim.tasks.bowl_common import bowl_subtasks, in_bowl, into_bowl
from moedp.sim.tasks.drawer_common import CLOSED, OPEN_TARGET, PREFERRED_YAW, KnobPull

DUCK, BOWL, DRAWER = "duck", "bowl", "drawer"
DRAWER_POS = (0.2, 0.2, 0.0)  # further left than in the drawer tasks: room for bowl and duck
INITIAL_OPENING = OPEN_TARGET  # m: the drawer starts pulled out this far


def duck_grasp_point(w) -> np.ndarray:
    return w.pos(DUCK) + w.rotation(DUCK) @ DuckObject.GRASP_POINT


def duck_finger_heading(w) -> float:
    """The fingers close across the duck's body (along its local y)."""
    return w.yaw(DUCK) + np.pi / 2


@register
class DuckPlaceDrawerClose(Task):
    name = "duck_place_drawer_close"
    description = "Put the toy duck into the bowl, then close the open drawer."
    horizon = 500
    disturbance_objects = (DUCK,)

    def movables(self) -> list[Movable]:
        return [
            Movable(BOWL, BowlObject, Placement(x=(0.02, 0.12), y=(-0.22, -0.14))),
            Movable(DUCK, DuckObject, Placement(x=(-0.1, 0.1), y=(-0.3, -0.06))),
        ]

    def fixtures(self) -> list[Fixture]:
        return [Fixture(DRAWER, DrawerObject, DRAWER_POS)]

    def arrange(self, world, rng) -> None:
        world.set_joint_qpos(Drawer(DRAWER).joint, INITIAL_OPENING)

    def build_subtasks(self) -> list[Subtask]:
        drawer = Drawer(DRAWER)
        return [
            *bowl_subtasks(DUCK, Bowl(BOWL)),
            Subtask("close_drawer", achieved=lambda w: drawer.opening(w) < CLOSED),
        ]

    def success(self, world, done) -> bool:
        return (
            Drawer(DRAWER).opening(world) < CLOSED
            and in_bowl(world, DUCK, Bowl(BOWL))
            and not world.is_grasped(DUCK)
        )

    def make_expert(self, world, seed, output_max) -> Expert:
        drawer, bowl = Drawer(DRAWER), Bowl(BOWL)
        out = drawer.open_direction(world)
        # fingers across the knob's stem, the hand parallel to the drawer front (see drawer_common)
        knob_yaw = nearest_symmetric_yaw(float(np.arctan2(out[1], out[0])) + np.pi / 2, PREFERRED_YAW, np.pi)
        skills = [
            into_bowl(DUCK, bowl, (0.0, 0.0), duck_grasp_point, duck_finger_heading, DuckObject.HEIGHT),
            KnobPull(
                DRAWER,
                drawer.handle_point,
                knob_yaw,
                -out,
                finished=lambda w: drawer.opening(w) < CLOSED,
                clearance=lambda w: w.table_top + 0.1,
            ),
        ]
        return Expert(world, skills, Servo(output_max), seed)
