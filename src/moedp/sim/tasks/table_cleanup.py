"""Table Cleanup: three coloured cubes on the table go into a bin, in any order.

The expert uses a fixed order (red, green, blue). Each cube is disturbable.
"""

from __future__ import annotations

import numpy as np

from moedp.sim import objects
from moedp.sim.primitives import Expert, PickPlace, Servo
from moedp.sim.registry import register
from moedp.sim.task import Fixture, Movable, Placement, Subtask, Task
from moedp.sim.tasks.common import container_subtasks

CUBE_HALF = 0.02
BIN = "bin"
BIN_POS = (0.0, 0.2, 0.03)  # body origin: wall centre height above the table
BIN_INNER = (0.09, 0.09)
BIN_HEIGHT = 0.06
CUBES = ("red_cube", "green_cube", "blue_cube")
# release slots inside the bin (xy offsets from its centre), one per cube so they do not stack
SLOTS = {"red_cube": (-0.045, -0.03), "green_cube": (0.045, -0.03), "blue_cube": (0.0, 0.04)}


@register
class TableCleanup(Task):
    name = "table_cleanup"
    description = "Put the red, green and blue cubes into the bin (any order)."
    horizon = 600
    disturbance_objects = CUBES

    def movables(self) -> list[Movable]:
        # y <= -0.03 keeps each cube 13 cm from the bin wall (y = 0.10): the Panda hand is
        # ~20 cm long along the finger axis and hit the wall when grasping closer cubes
        spots = Placement(x=(-0.14, 0.14), y=(-0.26, -0.03))
        return [
            Movable(
                cube, lambda name: objects.cube(name, CUBE_HALF, objects.COLOURS[name.split("_")[0]]), spots
            )
            for cube in CUBES
        ]

    def fixtures(self) -> list[Fixture]:
        return [Fixture(BIN, lambda name: objects.Container(name, BIN_INNER, BIN_HEIGHT), BIN_POS)]

    def build_subtasks(self) -> list[Subtask]:
        extents = np.array([*BIN_INNER, BIN_HEIGHT / 2])
        subtasks = []
        for cube in CUBES:
            subtasks += container_subtasks(cube, BIN, extents)
        return subtasks

    def make_expert(self, world, seed, output_max) -> Expert:
        servo = Servo(output_max)
        bin_top = world.table_top + BIN_HEIGHT
        floor = -BIN_HEIGHT / 2 + 0.01  # inner floor relative to the bin origin (wall 1 cm)

        def release_at(cube):
            # open the fingers with the cube ~1 cm above the floor, in its own slot
            offset = np.array([*SLOTS[cube], floor + CUBE_HALF + 0.012])
            return lambda w: w.pos(BIN) + offset

        extents = np.array([*BIN_INNER, BIN_HEIGHT / 2])
        skills = [
            PickPlace(
                cube,
                release_at(cube),
                placed=lambda w, c=cube: w.inside(c, BIN, extents),
                clearance=lambda w: bin_top + 2 * CUBE_HALF,
            )
            for cube in CUBES
        ]
        return Expert(world, skills, servo, seed)
