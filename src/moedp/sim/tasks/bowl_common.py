"""What the duck tasks share: objects that go into a (movable) bowl.

`bowl_subtasks` gives the usual ``pick_<obj>`` / ``place_<obj>`` pair with "in the bowl" as
the goal; `into_bowl` is the expert's skill that drops an object into the bowl at a slot.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from moedp.sim.primitives import PickPlace, nearest_symmetric_yaw
from moedp.sim.tableware import Bowl
from moedp.sim.task import Subtask
from moedp.sim.tasks.common import LIFT_HEIGHT
from moedp.sim.tasks.drawer_common import PREFERRED_YAW

SETTLED_SPEED = 0.05  # m/s: slower than this relative to the bowl counts as at rest in it
DROP_HEIGHT = 0.015  # m above the bowl floor where the expert lets go of an object's bottom


def in_bowl(world, obj: str, bowl: Bowl) -> bool:
    """The object's origin (the centre of its bottom face) inside the bowl."""
    return bowl.contains(world, world.pos(obj))


def rests_in_bowl(world, obj: str, bowl: Bowl) -> bool:
    """In the bowl, let go of, and at rest relative to it (it may ride along with the bowl)."""
    riding = abs(world.speed(obj) - world.speed(bowl.name))
    return in_bowl(world, obj, bowl) and not world.is_grasped(obj) and riding < SETTLED_SPEED


def bowl_subtasks(obj: str, bowl: Bowl) -> list[Subtask]:
    """``pick_<obj>`` then ``place_<obj>`` (into the bowl).

    The pick latches once the object is held and lifted, and is lost when it lies on the table
    again outside the bowl (dropped, or put back by the disturbance); the place latches once the
    object rests in the bowl (not held, settled) and is lost when it leaves the bowl, so a
    settling wobble does not flicker it.
    """

    def picked(w):
        return in_bowl(w, obj, bowl) or (w.is_grasped(obj) and w.pos(obj)[2] > w.table_top + LIFT_HEIGHT)

    def back_on_table(w):
        return not in_bowl(w, obj, bowl) and not w.is_grasped(obj) and w.pos(obj)[2] < w.table_top + 0.01

    return [
        Subtask(f"pick_{obj}", achieved=picked, lost=back_on_table),
        Subtask(
            f"place_{obj}",
            achieved=lambda w: rests_in_bowl(w, obj, bowl),
            lost=lambda w: not in_bowl(w, obj, bowl),
        ),
    ]


def into_bowl(
    obj: str,
    bowl: Bowl,
    slot: tuple[float, float],
    grasp_point: Callable,
    finger_heading: Callable,
    object_height: float,
) -> PickPlace:
    """`PickPlace` that lets go of ``obj`` with its bottom `DROP_HEIGHT` above the bowl floor at
    ``slot`` (x, y in world axes from the bowl's centre).

    ``grasp_point(world)`` is where the fingers close; they close along ``finger_heading(world)``
    (mod pi, the one nearest `PREFERRED_YAW`). While carrying, the object's bottom keeps 3 cm
    above the bowl's rim.
    """

    def release(w):
        target = bowl.to_world(w, [0.0, 0.0, bowl.FLOOR_Z + DROP_HEIGHT])
        target[:2] += slot
        # where the grip site must be for the object's origin to be at the target
        return target + (w.eef_pos - w.pos(obj) if w.is_grasped(obj) else grasp_point(w) - w.pos(obj))

    def clearance(w):
        held_below = w.eef_pos[2] - w.pos(obj)[2] if w.is_grasped(obj) else object_height
        return bowl.rim_top_z(w) + 0.03 + held_below

    return PickPlace(
        obj,
        release,
        placed=lambda w: rests_in_bowl(w, obj, bowl),
        clearance=clearance,
        grasp_point=grasp_point,
        grasp_yaw=lambda w, e: nearest_symmetric_yaw(finger_heading(w), PREFERRED_YAW, np.pi),
    )
