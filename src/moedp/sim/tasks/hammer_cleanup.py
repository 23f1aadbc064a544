"""Hammer Cleanup: open the drawer, put the hammer in it, close it.

The hammer lies on the table in front of the cabinet, handle roughly along x (the drawer's
width), so it drops into the opened drawer without turning. Disturbable: the hammer.
"""

from __future__ import annotations

import numpy as np

from moedp.sim.fixtures import HammerObject
from moedp.sim.registry import register
from moedp.sim.task import Movable, Placement
from moedp.sim.tasks.drawer_common import DrawerCleanup, PickPlaceAt

HAMMER = "hammer"


@register
class HammerCleanup(DrawerCleanup):
    name = "hammer_cleanup"
    description = "Open the drawer, put the hammer in it, close the drawer."
    item = HAMMER
    disturbance_objects = (HAMMER,)

    def movables(self) -> list[Movable]:
        # in front of the cabinet, far enough from the opened drawer's knob (y ~ -0.13 m) that
        # the hand (21 cm long, across the handle) clears it when it reaches down for the hammer
        return [Movable(HAMMER, HammerObject, Placement(x=(-0.12, 0.1), y=(-0.33, -0.26), yaw=(-0.3, 0.3)))]

    def item_centre(self, world) -> np.ndarray:
        return world.pos(HAMMER) + world.rotation(HAMMER) @ HammerObject.CENTRE

    def item_skill(self, world, drawer, release) -> PickPlaceAt:
        # grasp the handle at the hammer's origin, fingers closing across it; carry the hammer
        # (4 cm tall, hanging from the grip site) above the cabinet top
        clearance = lambda w: drawer.top_z(w) + 2 * HammerObject.HALF_HEIGHT  # noqa: E731
        return PickPlaceAt(HAMMER, release, self.placed, clearance,
                           point=lambda w: w.pos(HAMMER), finger_heading=lambda w: w.yaw(HAMMER) + np.pi / 2)
