"""Hammer Cleanup: open the drawer, put the hammer in it, close it.

The hammer lies on the table at the front right, its handle roughly along y (the drawer's
width), head towards the cabinet, so it drops into the opened drawer without turning. The expert holds it by
the handle near the head, fingers closing across the handle. Disturbable: the hammer.
"""

from __future__ import annotations

import numpy as np

from moedp.sim.fixtures import HammerObject
from moedp.sim.primitives import PickPlace
from moedp.sim.registry import register
from moedp.sim.task import Movable, Placement
from moedp.sim.tasks.drawer_common import DrawerCleanup, pick_at

HAMMER = "hammer"


@register
class HammerCleanup(DrawerCleanup):
    name = "hammer_cleanup"
    description = "Open the drawer, put the hammer in it, close the drawer."
    item = HAMMER
    disturbance_objects = (HAMMER,)

    def movables(self) -> list[Movable]:
        # front right; the hand (5 cm either side of the handle) stays clear of the cabinet (y > -0.04 m)
        spots = Placement(x=(-0.1, 0.04), y=(-0.25, -0.12), yaw=(np.pi / 2 - 0.3, np.pi / 2 + 0.3))
        return [Movable(HAMMER, HammerObject, spots)]

    def item_centre(self, world) -> np.ndarray:
        return world.pos(HAMMER) + world.rotation(HAMMER) @ HammerObject.CENTRE

    def item_skill(self, world, drawer, release) -> PickPlace:
        # grasp the handle at the hammer's origin, fingers closing across it; carry the hammer
        # (4 cm tall, hanging from the grip site) above the cabinet top
        clearance = lambda w: drawer.top_z(w) + 2 * HammerObject.HALF_HEIGHT  # noqa: E731
        return pick_at(
            HAMMER,
            release,
            self.placed,
            clearance,
            point=lambda w: w.pos(HAMMER),
            finger_heading=lambda w: w.yaw(HAMMER) + np.pi / 2,
        )
