"""Mug Cleanup: open the drawer, put the mug in it, close it.

The mug stands on the table at the front right at any heading. The expert pinches its wall
at the rim (one finger inside the cup) on the side facing the robot, so the hand (21 cm along
the fingers) points at the robot, away from the drawer, and lowers the mug upright into it.
Disturbable: the mug.
"""

from __future__ import annotations

import numpy as np

from moedp.sim.fixtures import MugObject
from moedp.sim.primitives import PickPlace, wrap_angle
from moedp.sim.registry import register
from moedp.sim.task import Movable, Placement
from moedp.sim.tasks.drawer_common import DrawerCleanup, pick_at

MUG = "mug"
RIM_GRASP_DEPTH = 0.015  # m below the rim where the grip site closes (finger pads on the wall)
# The cup wall is 12 flat plates, plate k centred at local heading k * 30 deg; plate 0 carries
# the handle, so the fingers never go there.
PLATE_HEADINGS = np.arange(1, 12) * np.pi / 6


def rim_heading(world) -> float:
    """World heading (from the mug's axis) of the wall plate to pinch: the one facing the robot (-x)."""
    headings = world.yaw(MUG) + PLATE_HEADINGS
    return float(headings[np.argmin([abs(wrap_angle(h - np.pi)) for h in headings])])


@register
class MugCleanup(DrawerCleanup):
    name = "mug_cleanup"
    description = "Open the drawer, put the mug in it, close the drawer."
    item = MUG
    disturbance_objects = (MUG,)

    def movables(self) -> list[Movable]:
        # front right, clear of the cabinet (y > -0.04 m)
        return [Movable(MUG, MugObject, Placement(x=(-0.1, 0.04), y=(-0.25, -0.12)))]

    def item_centre(self, world) -> np.ndarray:
        return world.pos(MUG) + world.rotation(MUG) @ np.array([0.0, 0.0, MugObject.RIM_HEIGHT / 2])

    def item_skill(self, world, drawer, release) -> PickPlace:
        def rim_point(w):
            h = rim_heading(w)
            radial = MugObject.WALL_RADIUS * np.array([np.cos(h), np.sin(h), 0.0])
            return w.pos(MUG) + radial + w.rotation(MUG)[:, 2] * (MugObject.RIM_HEIGHT - RIM_GRASP_DEPTH)

        # carry the mug (hanging 5.5 cm below the grip site) above the cabinet top
        clearance = lambda w: drawer.top_z(w) + MugObject.RIM_HEIGHT  # noqa: E731
        # the fingers close across the wall, i.e. along the radial heading
        return pick_at(MUG, release, self.placed, clearance, point=rim_point, finger_heading=rim_heading)
