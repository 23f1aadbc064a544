"""Duck Place Bowl Transport (the paper's real-robot task, simulated): put the toy duck into the
bowl, then the strawberry, then carry the bowl onto the target area (a green mat).

The bowl stands at the front right, duck and strawberry in the middle of the table, the mat at
the left. The expert drops the duck and the strawberry into their own spots in the bowl, then
pinches the bowl's rim on the side facing the robot (one finger inside, fingers closing along
the radius), carries it, contents and all, to the mat and sets it down there.
Disturbable: the duck, the strawberry.
"""

from __future__ import annotations

import numpy as np

from moedp.sim.primitives import Expert, PickPlace, Servo, nearest_symmetric_yaw
from moedp.sim.registry import register
from moedp.sim.tableware import Bowl, BowlObject, DuckObject, StrawberryObject, TargetAreaObject
from moedp.sim.task import Fixture, Movable, Placement, Subtask, Task
from moedp.sim.tasks.bowl_common import bowl_subtasks, in_bowl, into_bowl
from moedp.sim.tasks.common import LIFT_HEIGHT
from moedp.sim.tasks.drawer_common import PREFERRED_YAW
from moedp.sim.tasks.duck_place_drawer_close import duck_finger_heading, duck_grasp_point

DUCK, STRAWBERRY, BOWL, TARGET = "duck", "strawberry", "bowl", "target_area"
TARGET_POS = (0.0, 0.22, 0.0)
# spots in the bowl (world x, y from its centre): apart, so the strawberry does not land on the
# duck, and in the half away from the robot, where the open inner finger of the rim pinch
# (4 cm inside the wall) does not reach
SLOTS = {DUCK: (0.025, -0.02), STRAWBERRY: (0.02, 0.045)}
ON_TARGET = 0.05  # m: the bowl's centre at most this far from the mat's centre
RIM_GRASP_DEPTH = 0.02  # m below the rim where the grip site closes on the bowl's wall
SET_DOWN_HEIGHT = 0.006  # m above the mat where the expert lets go of the bowl's bottom


def bowl_on_target(w, bowl: Bowl) -> bool:
    """The bowl stands upright on the mat with its centre near the mat's centre."""
    offset = w.pos(BOWL) - w.pos(TARGET)
    return bool(
        np.hypot(offset[0], offset[1]) < ON_TARGET
        and abs(offset[2] - TargetAreaObject.TOP) < 0.01
        and bowl.upright(w, 0.98)
    )


@register
class DuckPlaceBowlTransport(Task):
    name = "duck_place_bowl_transport"
    description = "Put the duck into the bowl, then the strawberry, then move the bowl onto the target area."
    horizon = 700
    disturbance_objects = (DUCK, STRAWBERRY)

    def movables(self) -> list[Movable]:
        middle = Placement(x=(-0.1, 0.12), y=(-0.08, 0.04))
        return [
            Movable(BOWL, BowlObject, Placement(x=(-0.04, 0.08), y=(-0.26, -0.18))),
            Movable(DUCK, DuckObject, middle),
            Movable(STRAWBERRY, StrawberryObject, middle),
        ]

    def fixtures(self) -> list[Fixture]:
        return [Fixture(TARGET, TargetAreaObject, TARGET_POS)]

    def build_subtasks(self) -> list[Subtask]:
        bowl = Bowl(BOWL)
        both_in = lambda w: in_bowl(w, DUCK, bowl) and in_bowl(w, STRAWBERRY, bowl)  # noqa: E731

        def bowl_picked(w):
            return both_in(w) and w.is_grasped(BOWL) and w.pos(BOWL)[2] > w.table_top + LIFT_HEIGHT

        return [
            *bowl_subtasks(DUCK, bowl),
            *bowl_subtasks(STRAWBERRY, bowl),
            # latched: lost if the bowl is put down again off the mat, or spills
            Subtask(
                "pick_bowl",
                achieved=bowl_picked,
                lost=lambda w: (
                    not both_in(w)
                    or (
                        not w.is_grasped(BOWL)
                        and w.pos(BOWL)[2] < w.table_top + 0.01
                        and not bowl_on_target(w, bowl)
                    )
                ),
            ),
            Subtask("place_bowl", achieved=lambda w: self.success(w, [])),
        ]

    def success(self, world, done) -> bool:
        bowl = Bowl(BOWL)
        return (
            bowl_on_target(world, bowl)
            and not world.is_grasped(BOWL)
            and all(in_bowl(world, o, bowl) and not world.is_grasped(o) for o in (DUCK, STRAWBERRY))
        )

    def make_expert(self, world, seed, output_max) -> Expert:
        bowl = Bowl(BOWL)

        def strawberry_point(w):
            return w.pos(STRAWBERRY) + w.rotation(STRAWBERRY)[:, 2] * StrawberryObject.GRASP_HEIGHT

        def rim_heading(w):
            return bowl.rim_heading(w, towards=np.pi)  # the side facing the robot

        def release_bowl(w):
            target = world.pos(TARGET) + np.array([0.0, 0.0, TargetAreaObject.TOP + SET_DOWN_HEIGHT])
            held = (
                w.eef_pos - w.pos(BOWL)
                if w.is_grasped(BOWL)
                else bowl.rim_point(w, rim_heading(w), RIM_GRASP_DEPTH) - w.pos(BOWL)
            )
            return target + held

        skills = [
            into_bowl(DUCK, bowl, SLOTS[DUCK], duck_grasp_point, duck_finger_heading, DuckObject.HEIGHT),
            into_bowl(
                STRAWBERRY,
                bowl,
                SLOTS[STRAWBERRY],
                strawberry_point,
                lambda w: PREFERRED_YAW,
                StrawberryObject.HEIGHT,
            ),
            PickPlace(
                BOWL,
                release_bowl,
                placed=lambda w: self.success(w, []),
                clearance=lambda w: w.table_top + Bowl.RIM_Z,
                grasp_point=lambda w: bowl.rim_point(w, rim_heading(w), RIM_GRASP_DEPTH),
                # the fingers close along the radius
                grasp_yaw=lambda w, e: nearest_symmetric_yaw(rim_heading(w), PREFERRED_YAW, np.pi),
            ),
        ]
        return Expert(world, skills, Servo(output_max), seed)
