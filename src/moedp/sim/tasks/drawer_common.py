"""What Hammer Cleanup and Mug Cleanup share: open the drawer, put one object in, close it.

The cabinet stands at the back left of the table (seen from the robot) with its drawer
facing the robot (world -x); the object starts at the front right. The agentview camera
(behind the table, looking at the robot) sees the object, the cabinet and, over the cabinet,
the opened drawer. The object zone keeps to x >= -0.1 m: nearer the robot's base the arm
tracks the expert's fast descents poorly (2-3 cm off at x = -0.22 m). A subclass names the
object (``item``), its placement, where its middle is, and how the expert picks it.
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from moedp.sim.fixtures import Drawer, DrawerObject
from moedp.sim.primitives import CLOSE, Expert, PickPlace, Pull, Servo, nearest_symmetric_yaw
from moedp.sim.task import Fixture, Subtask, Task

DRAWER = "drawer"
DRAWER_POS = (0.2, 0.1, 0.0)  # cabinet bottom centre on the table top
DRAWER_YAW = 0.0  # the drawer's front (local -x) faces the robot
OPENED = 0.15  # m open: the "open_drawer" subtask is done (room for the object)
OPEN_TARGET = 0.18  # m the expert pulls it to (the slide allows 0.22)
CLOSED = 0.01  # m open or less counts as closed
SETTLED_SPEED = 0.05  # m/s: an object moving slower than this relative to the drawer has come to rest
# The grip site's yaw (its x axis, along which the fingers close) is pi/2 at the Panda's home
# pose, where the wrist joint q7 is 0.79 rad, and q7 rises as the yaw falls. At yaw 3pi/4 q7 is
# mid-range (0), so a grasp that works at yaw a or a + pi takes the one nearer 3pi/4 and the
# wrist never turns more than pi/2 from there (q7 limits +-2.9 rad).
PREFERRED_YAW = 0.75 * np.pi


def pick_at(obj, release, placed, clearance, point, finger_heading) -> PickPlace:
    """`PickPlace` grasping ``point(world)`` with the fingers closing along the heading
    ``finger_heading(world)`` (mod pi, taking the one nearest `PREFERRED_YAW`)."""
    return PickPlace(
        obj,
        release,
        placed,
        clearance,
        grasp_point=point,
        grasp_yaw=lambda w, e: nearest_symmetric_yaw(finger_heading(w), PREFERRED_YAW, np.pi),
    )


class KnobPull(Pull):
    """`Pull` that keeps pulling through a few steps in which a finger pad loses contact.

    The knob is fixed to the drawer and cannot follow the hand's jitter across the pinch, so
    one pad's contact flickers while the other pushes; plain `Pull` would let go and start
    over at once, and a noisy expert then opens the drawer in many short tugs.
    """

    GRACE_STEPS = 4

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.ungripped = 0

    def reset(self) -> None:
        super().reset()
        self.ungripped = 0

    def act(self, expert: Expert) -> np.ndarray:
        world = expert.world
        if self.pulling and not world.is_grasped(self.handle) and self.ungripped < self.GRACE_STEPS:
            self.ungripped += 1
            target = self.grip_point(world) + 0.05 * self.direction
            return expert.servo_to(target, self.grip_yaw, CLOSE, speed=0.5)
        if world.is_grasped(self.handle):
            self.ungripped = 0
        return super().act(expert)


class DrawerCleanup(Task):
    """Base of the drawer tasks. Subtasks: open_drawer, <item>_in_drawer, close_drawer."""

    item: ClassVar[str]
    horizon = 700

    # --- what a subclass says about its object -------------------------------------
    def item_centre(self, world) -> np.ndarray:
        """World position of the middle of the object (what must end up in the drawer)."""
        return world.pos(self.item)

    def item_skill(self, world, drawer: Drawer, release) -> PickPlace:
        """The expert's skill that picks the object and lets go of it at ``release(world)``."""
        raise NotImplementedError

    # --- shared spec ---------------------------------------------------------------
    def fixtures(self) -> list[Fixture]:
        return [Fixture(DRAWER, DrawerObject, DRAWER_POS, DRAWER_YAW)]

    def in_drawer(self, world) -> bool:
        return Drawer(DRAWER).contains(world, self.item_centre(world))

    def placed(self, world) -> bool:
        """In the drawer, let go of, and settled: not still dropping or tipping, though it
        may ride along with the drawer."""
        riding = abs(world.speed(self.item) - abs(Drawer(DRAWER).speed(world)))
        return self.in_drawer(world) and not world.is_grasped(self.item) and riding < SETTLED_SPEED

    def build_subtasks(self) -> list[Subtask]:
        drawer = Drawer(DRAWER)

        def closed(w):
            return drawer.opening(w) < CLOSED

        return [
            # latched: closing it again before the object is in undoes it
            Subtask(
                "open_drawer",
                achieved=lambda w: drawer.opening(w) >= OPENED,
                lost=lambda w: closed(w) and not self.in_drawer(w),
            ),
            Subtask(f"{self.item}_in_drawer", achieved=self.placed, lost=lambda w: not self.in_drawer(w)),
            Subtask("close_drawer", achieved=lambda w: closed(w) and self.in_drawer(w)),
        ]

    def success(self, world, done) -> bool:
        return Drawer(DRAWER).opening(world) < CLOSED and self.in_drawer(world)

    def make_expert(self, world, seed, output_max) -> Expert:
        drawer = Drawer(DRAWER)
        out = drawer.open_direction(world)
        # the fingers close across the knob's stem, which points out of the drawer, so the
        # hand (21 cm along the fingers) lies parallel to the drawer's front
        knob_yaw = nearest_symmetric_yaw(float(np.arctan2(out[1], out[0])) + np.pi / 2, PREFERRED_YAW, np.pi)
        knob_clearance = lambda w: w.table_top + 0.1  # noqa: E731  (nothing tall near the knob)

        def release(w):
            """Grip-site position at which the object's middle hangs over the drop point, at
            cabinet-top height: the hand (2 cm above the grip site, 21 cm long, longer than
            the uncovered drawer) then clears the cabinet top and the drawer front."""
            target = drawer.drop_point(w)
            target[2] = drawer.top_z(w)
            if w.is_grasped(self.item):
                target[:2] += (w.eef_pos - self.item_centre(w))[:2]
            return target

        skills = [
            KnobPull(
                DRAWER,
                drawer.handle_point,
                knob_yaw,
                out,
                finished=lambda w: drawer.opening(w) >= OPEN_TARGET or self.placed(w),
                clearance=knob_clearance,
            ),
            self.item_skill(world, drawer, release),
            KnobPull(
                DRAWER,
                drawer.handle_point,
                knob_yaw,
                -out,
                finished=lambda w: drawer.opening(w) < CLOSED,
                clearance=knob_clearance,
            ),
        ]
        return Expert(world, skills, Servo(output_max), seed)
