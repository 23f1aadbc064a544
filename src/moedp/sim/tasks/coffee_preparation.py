"""Coffee Preparation: put the mug on the coffee machine's tray, open the machine's lid, open
the drawer, take the pod out of the drawer and put it into the pod holder, close the lid.

The machine stands at the back right, facing the robot; the drawer cabinet (the drawer tasks'
fixture) at the back left, closed, with the pod lying in the front of its drawer; the mug at
the front. The lid turns on a vertical hinge at the holder's back corner and swings towards
+y, the robot's left (clockwise seen from above), to uncover the holder.

Expert: pinch the mug's rim on the side facing -y (fingers closing along y:
the hand, long along the finger axis, then stays clear of the column) and set it on the tray;
pinch the lid's post and swing the lid open; pull the drawer open by its knob; pick the pod
(fingers along y, clear of the drawer's front and the cabinet) and drop it into the holder;
swing the lid shut. Disturbable: the mug.
"""

from __future__ import annotations

import numpy as np

from moedp.sim.coffee_machine import CoffeeMachine, CoffeeMachineObject
from moedp.sim.fixtures import Drawer, DrawerObject, MugObject
from moedp.sim.primitives import Expert, PickPlace, Servo, Swing, nearest_symmetric_yaw, wrap_angle
from moedp.sim.registry import register
from moedp.sim.tableware import PodObject
from moedp.sim.task import Fixture, Movable, Placement, Subtask, Task
from moedp.sim.tasks.common import LIFT_HEIGHT
from moedp.sim.tasks.drawer_common import CLOSED, OPEN_TARGET, OPENED, PREFERRED_YAW, KnobPull

MUG, POD, MACHINE, DRAWER = "mug", "pod", "coffee_machine", "drawer"
MACHINE_POS = (0.1, -0.2, 0.0)
DRAWER_POS = (0.2, 0.2, 0.0)
# where the pod starts, in the drawer's frame (see fixtures.Drawer): in the front of the drawer,
# which the opened drawer uncovers, 4 cm or more from its front wall and from the cabinet so the
# hand fits, and near the middle across (the hand spans the drawer's width)
POD_X, POD_Y = (-0.095, -0.03), (-0.02, 0.02)
LID_OPENED = (
    1.45  # rad: the "open_lid" subtask (the pod's way in is clear from 1.3 rad, all the holder from 1.55)
)
LID_OPEN_TARGET = 1.6  # rad the expert swings it to
LID_CLOSED = 0.05  # rad or less counts as closed
SETTLED_SPEED = 0.05  # m/s
MUG_RIM_GRASP_DEPTH = 0.015  # m below the rim where the grip site closes on the mug's wall
MUG_PLATE_HEADINGS = np.arange(1, 12) * np.pi / 6  # the mug's wall plates but the handle's (see mug_cleanup)


def mug_rim_heading(world) -> float:
    """World heading (from the mug's axis) of the wall plate to pinch: the one facing -y."""
    headings = world.yaw(MUG) + MUG_PLATE_HEADINGS
    return float(headings[np.argmin([abs(wrap_angle(h + np.pi / 2)) for h in headings])])


@register
class CoffeePreparation(Task):
    name = "coffee_preparation"
    description = (
        "Put the mug on the coffee machine's tray, open the lid, open the drawer, "
        "put the pod from the drawer into the pod holder, close the lid."
    )
    horizon = 900
    disturbance_objects = (MUG,)

    def movables(self) -> list[Movable]:
        return [
            Movable(MUG, MugObject, Placement(x=(-0.12, 0.0), y=(-0.3, 0.0))),
            Movable(POD, PodObject, None),  # placed in the drawer by arrange()
        ]

    def fixtures(self) -> list[Fixture]:
        return [Fixture(MACHINE, CoffeeMachineObject, MACHINE_POS), Fixture(DRAWER, DrawerObject, DRAWER_POS)]

    def arrange(self, world, rng) -> None:
        drawer = Drawer(DRAWER)
        spot = [rng.uniform(*POD_X), rng.uniform(*POD_Y), Drawer.FLOOR_Z + PodObject.HALF_HEIGHT + 0.001]
        yaw = rng.uniform(-np.pi, np.pi)
        world.set_pose(
            POD, drawer.to_world(world, spot), np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])
        )

    # --- predicates ------------------------------------------------------------------
    def mug_on_tray(self, w) -> bool:
        return CoffeeMachine(MACHINE).on_tray(w, w.pos(MUG)) and w.rotation(MUG)[2, 2] > 0.95

    def pod_in_holder(self, w) -> bool:
        return CoffeeMachine(MACHINE).in_holder(w, w.pos(POD))

    def pod_placed(self, w) -> bool:
        return self.pod_in_holder(w) and not w.is_grasped(POD) and w.speed(POD) < SETTLED_SPEED

    def build_subtasks(self) -> list[Subtask]:
        machine, drawer = CoffeeMachine(MACHINE), Drawer(DRAWER)
        lid_closed = lambda w: machine.lid_angle(w) < LID_CLOSED  # noqa: E731

        def mug_picked(w):
            return self.mug_on_tray(w) or (w.is_grasped(MUG) and w.pos(MUG)[2] > w.table_top + LIFT_HEIGHT)

        def mug_back_on_table(w):
            return not self.mug_on_tray(w) and not w.is_grasped(MUG) and w.pos(MUG)[2] < w.table_top + 0.01

        def pod_picked(w):
            return self.pod_in_holder(w) or (
                w.is_grasped(POD)
                and w.pos(POD)[2] > w.table_top + Drawer.FLOOR_Z + PodObject.HALF_HEIGHT + LIFT_HEIGHT
            )

        def pod_dropped(w):
            # let go of anywhere but over or in the holder, and come to rest
            return (
                not w.is_grasped(POD)
                and not machine.in_holder(w, w.pos(POD), above=0.05)
                and w.speed(POD) < SETTLED_SPEED
            )

        return [
            Subtask("pick_mug", achieved=mug_picked, lost=mug_back_on_table),
            Subtask(
                "mug_on_tray",
                achieved=lambda w: self.mug_on_tray(w) and not w.is_grasped(MUG),
                lost=lambda w: not self.mug_on_tray(w),
            ),
            # latched: closing it again before the pod is in undoes it
            Subtask(
                "open_lid",
                achieved=lambda w: machine.lid_angle(w) >= LID_OPENED,
                lost=lambda w: lid_closed(w) and not self.pod_in_holder(w),
            ),
            Subtask(
                "open_drawer",
                achieved=lambda w: drawer.opening(w) >= OPENED,
                lost=lambda w: drawer.opening(w) < CLOSED and drawer.contains(w, w.pos(POD)),
            ),
            Subtask("pick_pod", achieved=pod_picked, lost=pod_dropped),
            Subtask("pod_in_holder", achieved=self.pod_placed, lost=lambda w: not self.pod_in_holder(w)),
            Subtask("close_lid", achieved=lambda w: lid_closed(w) and self.pod_in_holder(w)),
        ]

    def success(self, world, done) -> bool:
        machine = CoffeeMachine(MACHINE)
        return (
            self.mug_on_tray(world)
            and not world.is_grasped(MUG)
            and self.pod_in_holder(world)
            and not world.is_grasped(POD)
            and machine.lid_angle(world) < LID_CLOSED
        )

    # --- expert ----------------------------------------------------------------------
    def make_expert(self, world, seed, output_max) -> Expert:
        machine, drawer = CoffeeMachine(MACHINE), Drawer(DRAWER)

        def mug_rim_point(w):
            h = mug_rim_heading(w)
            radial = MugObject.WALL_RADIUS * np.array([np.cos(h), np.sin(h), 0.0])
            return w.pos(MUG) + radial + w.rotation(MUG)[:, 2] * (MugObject.RIM_HEIGHT - MUG_RIM_GRASP_DEPTH)

        def mug_release(w):
            """Grip-site position that holds the mug's bottom 8 mm over the middle of the tray."""
            target = machine.to_world(w, machine.TRAY_CENTRE + [0.0, 0.0, 0.008])
            return target + ((w.eef_pos if w.is_grasped(MUG) else mug_rim_point(w)) - w.pos(MUG))

        def pod_point(w):
            return w.pos(POD) + np.array([0.0, 0.0, 0.003])

        def pod_release(w):
            """Grip-site position that holds the pod's bottom 8 mm above the holder's walls."""
            height = machine.HOLDER_TOP_Z - machine.HOLDER_FLOOR[2] + PodObject.HALF_HEIGHT + 0.008
            target = machine.holder_point(w, height)
            return target + ((w.eef_pos if w.is_grasped(POD) else pod_point(w)) - w.pos(POD))

        out = drawer.open_direction(world)
        knob_yaw = nearest_symmetric_yaw(float(np.arctan2(out[1], out[0])) + np.pi / 2, PREFERRED_YAW, np.pi)
        lid_clearance = lambda w: machine.top_z(w) - 0.015  # noqa: E731  (the post's middle, plus the style's carry)
        pod_started = lambda w: not drawer.contains(w, w.pos(POD), height=0.2)  # noqa: E731

        def lid_opened(w):
            # swing on to the target while holding the post; once let go of, open enough counts,
            # so the lid nudged back a little as the fingers open does not call the hand back
            angle = machine.lid_angle(w)
            held = w.is_grasped(MACHINE)
            return self.pod_in_holder(w) or angle >= LID_OPEN_TARGET or (angle >= LID_OPENED and not held)

        skills = [
            PickPlace(
                MUG,
                mug_release,
                placed=self.mug_on_tray,
                clearance=lambda w: machine.to_world(w, machine.TRAY_CENTRE)[2] + MugObject.RIM_HEIGHT,
                grasp_point=mug_rim_point,
                grasp_yaw=lambda w, e: nearest_symmetric_yaw(mug_rim_heading(w), PREFERRED_YAW, np.pi),
            ),
            Swing(
                MACHINE,
                machine.post_point,
                machine.pin,
                turn=-1,
                finished=lid_opened,
                clearance=lid_clearance,
            ),
            KnobPull(
                DRAWER,
                drawer.handle_point,
                knob_yaw,
                out,
                finished=lambda w: drawer.opening(w) >= OPEN_TARGET or pod_started(w),
                clearance=lambda w: w.table_top + 0.1,
            ),
            PickPlace(
                POD,
                pod_release,
                placed=self.pod_placed,
                clearance=lambda w: machine.top_z(w) + PodObject.HALF_HEIGHT,
                grasp_point=pod_point,
                grasp_yaw=lambda w, e: np.pi / 2,
            ),
            Swing(
                MACHINE,
                machine.post_point,
                machine.pin,
                turn=1,
                finished=lambda w: machine.lid_angle(w) < LID_CLOSED,
                clearance=lid_clearance,
            ),
        ]
        return Expert(world, skills, Servo(output_max), seed)
