"""Small objects of the duck and coffee tasks: a bowl, a toy duck, a strawberry, a coffee pod
and a target mat (MJCF in sim/assets/, all our own models built from primitives).

Each ``...Object`` is a robosuite ``MujocoXMLObject`` with a free joint (the mat has none), so
a task adds it to its scene like any robosuite object. `Bowl` answers what predicates and the
expert ask about a bowl in a running scene ("is this point in it?", "where do I pinch its
rim?") from the live MuJoCo state, through a `World`.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from robosuite.models.objects import MujocoXMLObject

from moedp.sim.primitives import wrap_angle

ASSETS = Path(__file__).parent / "assets"
FREE_JOINT = dict(type="free", damping="0.0005")


class BowlObject(MujocoXMLObject):
    """A light bowl (about 0.08 kg, 17.6 cm across, 5.6 cm tall); origin at the centre of its bottom."""

    def __init__(self, name: str = "bowl"):
        super().__init__(
            str(ASSETS / "bowl.xml"),
            name=name,
            joints=[dict(FREE_JOINT)],
            obj_type="all",
            duplicate_collision_geoms=True,
        )


class DuckObject(MujocoXMLObject):
    """A toy duck (about 0.035 kg): a box body with head, beak (local +x) and tail.

    Origin at the centre of its bottom face. The expert grasps the body behind the head,
    fingers closing across it (along local y).
    """

    BODY_HALF = np.array([0.03, 0.022, 0.018])
    GRASP_POINT = np.array([-0.012, 0.0, 0.024])  # behind the head, in the upper body (duck frame)
    HEIGHT = 0.061

    def __init__(self, name: str = "duck"):
        super().__init__(
            str(ASSETS / "duck.xml"),
            name=name,
            joints=[dict(FREE_JOINT)],
            obj_type="all",
            duplicate_collision_geoms=True,
        )


class StrawberryObject(MujocoXMLObject):
    """A strawberry (about 0.015 kg): an upright red cylinder with a green calyx and stem.

    Origin at the centre of its bottom face. Round, so any grasp heading works.
    """

    GRASP_HEIGHT = 0.02  # upper part of the cylinder
    HEIGHT = 0.0535

    def __init__(self, name: str = "strawberry"):
        super().__init__(
            str(ASSETS / "strawberry.xml"),
            name=name,
            joints=[dict(FREE_JOINT)],
            obj_type="all",
            duplicate_collision_geoms=True,
        )


class PodObject(MujocoXMLObject):
    """A coffee pod (about 0.015 kg), a cylinder 3.6 cm across, 3 cm tall; origin at its centre."""

    RADIUS = 0.018
    HALF_HEIGHT = 0.015

    def __init__(self, name: str = "pod"):
        super().__init__(
            str(ASSETS / "pod.xml"),
            name=name,
            joints=[dict(FREE_JOINT)],
            obj_type="all",
            duplicate_collision_geoms=True,
        )


class TargetAreaObject(MujocoXMLObject):
    """A flat 18 x 18 cm mat welded to the table (no joint): where a bowl must be set down."""

    HALF_SIZE = 0.09
    TOP = 0.002

    def __init__(self, name: str = "target_area"):
        super().__init__(
            str(ASSETS / "target_area.xml"),
            name=name,
            joints=None,
            obj_type="all",
            duplicate_collision_geoms=True,
        )


class Bowl:
    """Geometry of a `BowlObject` named ``name`` in a running scene (numbers from bowl.xml)."""

    INNER_RADIUS = 0.079
    WALL_RADIUS = 0.082  # middle of the wall, where a rim pinch closes
    FLOOR_Z = 0.006
    RIM_Z = 0.056
    OUTER_RADIUS = 0.085
    PLATES = 20  # wall plate k is centred at heading k * 2 pi / PLATES (bowl frame)

    def __init__(self, name: str = "bowl"):
        self.name = name

    def to_local(self, world, point) -> np.ndarray:
        return world.rotation(self.name).T @ (np.asarray(point, dtype=float) - world.pos(self.name))

    def to_world(self, world, local) -> np.ndarray:
        return world.pos(self.name) + world.rotation(self.name) @ np.asarray(local, dtype=float)

    def upright(self, world, tol: float = 0.9) -> bool:
        """The bowl's axis within ~25 deg of vertical."""
        return bool(world.rotation(self.name)[2, 2] > tol)

    def contains(self, world, point, margin: float = 0.0) -> bool:
        """Whether a world point lies inside the bowl: within its wall (``margin`` m in) and
        between its floor (1 cm below, for an object's origin on its bottom face) and its rim."""
        x, y, z = self.to_local(world, point)
        return bool(np.hypot(x, y) <= self.INNER_RADIUS - margin and self.FLOOR_Z - 0.01 <= z <= self.RIM_Z)

    def rim_heading(self, world, towards: float) -> float:
        """World heading (from the bowl's axis) of the wall plate whose heading is nearest ``towards``."""
        headings = world.yaw(self.name) + 2 * np.pi * np.arange(self.PLATES) / self.PLATES
        return float(headings[np.argmin([abs(wrap_angle(h - towards)) for h in headings])])

    def rim_point(self, world, heading: float, depth: float) -> np.ndarray:
        """World point on the middle of the wall at ``heading``, ``depth`` m below the rim."""
        radial = self.WALL_RADIUS * np.array([np.cos(heading), np.sin(heading), 0.0])
        return world.pos(self.name) + radial + world.rotation(self.name)[:, 2] * (self.RIM_Z - depth)

    def rim_top_z(self, world) -> float:
        return float(self.to_world(world, [0.0, 0.0, self.RIM_Z])[2])
