"""Pick Two Cubes (the paper's first real-robot task, simulated): put the green cube
into the container, then the red one. Order matters: red inside before green fails."""

from __future__ import annotations

import numpy as np

from moedp.sim import objects
from moedp.sim.primitives import Expert, PickPlace, Servo
from moedp.sim.registry import register
from moedp.sim.task import Fixture, Movable, Placement, Subtask, Task
from moedp.sim.tasks.common import container_subtasks

CUBE_HALF = 0.02
CONTAINER = "container"
CONTAINER_POS = (0.05, 0.18, 0.03)  # body origin: wall centre height above the table
CONTAINER_INNER = (0.08, 0.08)
CONTAINER_HEIGHT = 0.06
ORDER = ("green_cube", "red_cube")
SLOTS = {"green_cube": (-0.03, 0.0), "red_cube": (0.03, 0.0)}
EXTENTS = np.array([*CONTAINER_INNER, CONTAINER_HEIGHT / 2])


@register
class PickTwoCubes(Task):
    name = "pick_two_cubes"
    description = "Put the green cube into the container, then the red cube (order matters)."
    horizon = 450
    disturbance_objects = ORDER

    def movables(self) -> list[Movable]:
        # y <= -0.03 keeps each cube 12 cm from the container wall (y = 0.09), room for the hand
        spots = Placement(x=(-0.12, 0.12), y=(-0.24, -0.03))
        return [
            Movable(
                cube, lambda name: objects.cube(name, CUBE_HALF, objects.COLOURS[name.split("_")[0]]), spots
            )
            for cube in ORDER
        ]

    def fixtures(self) -> list[Fixture]:
        return [
            Fixture(
                CONTAINER,
                lambda name: objects.Container(name, CONTAINER_INNER, CONTAINER_HEIGHT),
                CONTAINER_POS,
            )
        ]

    def build_subtasks(self) -> list[Subtask]:
        return [s for cube in ORDER for s in container_subtasks(cube, CONTAINER, EXTENTS)]

    def failed(self, world) -> bool:
        # red went in while green was not there: the wrong order
        return world.inside("red_cube", CONTAINER, EXTENTS) and not world.inside(
            "green_cube", CONTAINER, EXTENTS
        )

    def make_expert(self, world, seed, output_max) -> Expert:
        rim = world.table_top + CONTAINER_HEIGHT
        floor = -CONTAINER_HEIGHT / 2 + 0.01  # inner floor relative to the container origin

        def release_at(cube):
            offset = np.array([*SLOTS[cube], floor + CUBE_HALF + 0.012])
            return lambda w: w.pos(CONTAINER) + offset

        skills = [
            PickPlace(
                cube,
                release_at(cube),
                placed=lambda w, c=cube: w.inside(c, CONTAINER, EXTENTS),
                clearance=lambda w: rim + 2 * CUBE_HALF,
            )
            for cube in ORDER
        ]
        return Expert(world, skills, Servo(output_max), seed)
