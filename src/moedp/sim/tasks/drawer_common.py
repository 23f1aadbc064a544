"""What Hammer Cleanup and Mug Cleanup share: open the drawer, put one object in, close it.

The cabinet stands at the back-left of the table with its drawer facing the table centre
(world -y), so the agentview camera sees the drawer from the side. A subclass names the
object (``item``), its placement, where its middle is, and how the expert picks it.
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from moedp.sim.fixtures import Drawer, DrawerObject
from moedp.sim.primitives import Expert, Grasp, PickPlace, Pull, Servo, nearest_symmetric_yaw
from moedp.sim.task import Fixture, Subtask, Task

DRAWER = "drawer"
DRAWER_POS = (0.0, 0.27, 0.0)  # cabinet bottom centre on the table top
DRAWER_YAW = np.pi / 2  # the drawer's front (local -x) faces world -y
OPENED = 0.15  # m open: the "open_drawer" subtask is done (room for the object)
OPEN_TARGET = 0.18  # m the expert pulls it to (the slide allows 0.22)
CLOSED = 0.01  # m open or less counts as closed
# Grip-site yaw of the Panda's home pose (wrist joint q7 = 0.79 rad). Lower yaws turn q7 up
# towards its 2.9 rad limit, so symmetric grasps pick the heading nearest home, and the knob
# (yaw 0 or pi) is taken at pi (q7 about -0.8).
HOME_YAW = np.pi / 2
KNOB_YAW_HINT = np.pi
RELEASE_ABOVE_TOP = 0.0  # release with the grip site at the cabinet-top height: the hand
# (2 cm above the grip site, 21 cm long) then clears the cabinet top and the drawer front


class PickPlaceAt(PickPlace):
    """`PickPlace` that grasps ``point(world)`` with the fingers closing along heading
    ``finger_heading(world)`` (mod pi, the one nearest the wrist's home), instead of at
    the object's origin, at the object's yaw nearest the current heading."""

    def __init__(self, obj, release, placed, clearance, point, finger_heading):
        super().__init__(obj, release, placed, clearance)
        self.grasp = Grasp(
            obj,
            point=point,
            yaw=lambda w, e: nearest_symmetric_yaw(finger_heading(w), HOME_YAW, np.pi),
            safe_z=lambda e: clearance(e.world) + e.style.carry,
        )


class DrawerCleanup(Task):
    """Base of the drawer tasks. Subtasks: open_drawer, <item>_in_drawer, close_drawer."""

    item: ClassVar[str]
    horizon = 700

    # --- what a subclass says about its object -------------------------------------
    def item_centre(self, world) -> np.ndarray:
        """World position of the middle of the object (what must end up in the drawer)."""
        return world.pos(self.item)

    def item_skill(self, world, drawer: Drawer, release) -> PickPlaceAt:
        """The expert's skill that picks the object and lets go of it at ``release(world)``."""
        raise NotImplementedError

    # --- shared spec ---------------------------------------------------------------
    def fixtures(self) -> list[Fixture]:
        return [Fixture(DRAWER, DrawerObject, DRAWER_POS, DRAWER_YAW)]

    def in_drawer(self, world) -> bool:
        return Drawer(DRAWER).contains(world, self.item_centre(world))

    def placed(self, world) -> bool:
        return self.in_drawer(world) and not world.is_grasped(self.item)

    def build_subtasks(self) -> list[Subtask]:
        drawer = Drawer(DRAWER)

        def closed(w):
            return drawer.opening(w) < CLOSED

        return [
            # latched: closing it again before the object is in undoes it
            Subtask("open_drawer", achieved=lambda w: drawer.opening(w) >= OPENED,
                    lost=lambda w: closed(w) and not self.in_drawer(w)),
            Subtask(f"{self.item}_in_drawer", achieved=self.placed, lost=lambda w: not self.in_drawer(w)),
            Subtask("close_drawer", achieved=lambda w: closed(w) and self.in_drawer(w)),
        ]

    def success(self, world, done) -> bool:
        return Drawer(DRAWER).opening(world) < CLOSED and self.in_drawer(world)

    def make_expert(self, world, seed, output_max) -> Expert:
        drawer = Drawer(DRAWER)
        out = drawer.open_direction(world)
        # the fingers close along the grip site's x axis (its "yaw"), here across the knob's
        # stem, which points out of the drawer
        knob_yaw = nearest_symmetric_yaw(float(np.arctan2(out[1], out[0])) + np.pi / 2, KNOB_YAW_HINT, np.pi)
        knob_clearance = lambda w: w.table_top + 0.1  # noqa: E731  (nothing tall near the knob)

        def release(w):
            """Grip-site position at which the object's middle hangs over the drop point."""
            target = drawer.drop_point(w)
            target[2] = drawer.top_z(w) + RELEASE_ABOVE_TOP
            if w.is_grasped(self.item):
                target[:2] += (w.eef_pos - self.item_centre(w))[:2]
            return target

        skills = [
            Pull(DRAWER, drawer.handle_point, knob_yaw, out,
                 finished=lambda w: drawer.opening(w) >= OPEN_TARGET or self.placed(w), clearance=knob_clearance),
            self.item_skill(world, drawer, release),
            Pull(DRAWER, drawer.handle_point, knob_yaw, -out,
                 finished=lambda w: drawer.opening(w) < CLOSED, clearance=knob_clearance),
        ]
        return Expert(world, skills, Servo(output_max), seed)
