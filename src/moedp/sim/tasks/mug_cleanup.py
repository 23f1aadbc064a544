"""Mug Cleanup: open the drawer, put the mug in it, close it.

The mug stands on the table in front of the cabinet at any heading. The expert pinches its
wall at the rim (one finger inside the cup), on the side away from the drawer, and lowers it
upright into the drawer. Disturbable: the mug.
"""

from __future__ import annotations

import numpy as np

from moedp.sim.fixtures import MugObject
from moedp.sim.registry import register
from moedp.sim.task import Movable, Placement
from moedp.sim.tasks.drawer_common import DrawerCleanup, PickPlaceAt

MUG = "mug"
RIM_GRASP_DEPTH = 0.015  # m below the rim where the grip site closes (finger pads on the wall)


def rim_side(world) -> float:
    """+1 or -1: which of the mug's wall plates at local +-y to pinch: the one farther from
    the drawer, so the hand (21 cm long, along the pinch) stays clear of the drawer's knob."""
    return 1.0 if world.rotation(MUG)[1, 1] < 0 else -1.0


@register
class MugCleanup(DrawerCleanup):
    name = "mug_cleanup"
    description = "Open the drawer, put the mug in it, close the drawer."
    item = MUG
    disturbance_objects = (MUG,)

    def movables(self) -> list[Movable]:
        # in front of the cabinet, clear of the opened drawer and its knob (y ~ -0.13 m)
        return [Movable(MUG, MugObject, Placement(x=(-0.12, 0.1), y=(-0.33, -0.24)))]

    def item_centre(self, world) -> np.ndarray:
        return world.pos(MUG) + world.rotation(MUG) @ np.array([0.0, 0.0, MugObject.RIM_HEIGHT / 2])

    def item_skill(self, world, drawer, release) -> PickPlaceAt:
        def rim_point(w):
            local = np.array([0.0, rim_side(w) * MugObject.WALL_RADIUS, MugObject.RIM_HEIGHT - RIM_GRASP_DEPTH])
            return w.pos(MUG) + w.rotation(MUG) @ local

        # carry the mug (hanging 5.5 cm below the grip site) above the cabinet top
        clearance = lambda w: drawer.top_z(w) + MugObject.RIM_HEIGHT  # noqa: E731
        # the fingers close across the wall, i.e. along the mug's local y axis
        return PickPlaceAt(MUG, release, self.placed, clearance,
                           point=rim_point, finger_heading=lambda w: w.yaw(MUG) + np.pi / 2)
